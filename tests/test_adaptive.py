"""Adaptive law (4.10), estimator (4.15)/(4.16), remedies (§5.5), guards and the common API.

No plant is needed: the Lyapunov tests script the system (4.6) directly, and the short
closed-loop tests fly a kinematic "kite" on the unit sphere whose turning responds to u
exactly as the controller's model says (side force along body y).
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from kite_controller import (AdaptiveController, AdaptiveControllerConfig, ControllerOutput, PIControllerConfig,
                             make_controller)
from kite_controller import geometry as geo
from kite_controller.adaptive import DEFAULT_CY, PRINTED_LAW_VALUES, THESIS_VALUES, TUNED_VALUES, WeightEstimator, control_increment, sensitivities
from kite_controller.bspline import UniformBSpline
from kite_msgs_py.config import ConfigError
from kite_msgs_py.frames import quaternion_from_matrix
from kite_msgs_py.measurement import MeasurementSet
from scripted_kite import circle_set

LIM = 0.015


# ----------------------------------------------------------------------------- helpers
def sphere_measurement(stamp_ns, v, w, theta, speed, u=0.0, radius=300.0, cy=DEFAULT_CY, mass=20.0,
                       area=11.0, density=1.225):
    """A consistent measurement set for a kite at p(v, w) heading θ at |γ̇| = speed with
    the side-force response of the point-mass model (no wind, airspeed = |ṙ|)."""
    g = geo.patch(v, w)
    e1, e2 = geo.tangent_basis(v, w)
    t = math.cos(theta) * e1 + math.sin(theta) * e2
    jt = np.cross(g, t)
    kappa = toy_curvature(u, radius, cy, mass, area, density)
    r = radius * g
    rd = radius * speed * t
    rdd = radius * speed**2 * (kappa * jt - g)
    q = quaternion_from_matrix(np.column_stack((t, jt, g)))
    return MeasurementSet(int(stamp_ns), r, rd, rdd, -rd, q)


def toy_curvature(u, radius, cy, mass, area, density):
    """κ_g of the toy kite: side acceleration ρ v_a² S C_y u/(2m) with v_a = r|γ̇|, per r|γ̇|²."""
    return density * radius * area * cy * u / (2.0 * mass)


def fly_toy(controller, duration=60.0, start=None, rate=10.0, cy=DEFAULT_CY, mass=10.0, speed=0.1, radius=300.0):
    """Fly the kinematic kite; returns (t, |γ − γ_t|, u, outputs)."""
    v, w, th = start if start is not None else (0.02, math.radians(28.0), 0.5)
    x = np.array([v, w, th])
    u = 0.0

    def rhs(x, u):
        v, w, th = x
        kappa = toy_curvature(u, radius, cy, mass, 11.0, 1.225)
        return np.array([speed * math.cos(th) / math.cos(w), speed * math.sin(th),
                         speed * (kappa - math.tan(w) * math.cos(th))])

    dt = 1.0 / rate
    ts, errs, us, outs = [], [], [], []
    for k in range(int(round(duration * rate))):
        m = sphere_measurement(round(k * dt * 1e9), *x, speed, u, radius, cy, mass)
        out = controller.update(m)
        outs.append(out)
        u = out.steering
        ts.append(k * dt)
        errs.append(np.linalg.norm(geo.patch(x[0], x[1]) - out.reference))
        us.append(u)
        h = dt / 10
        for _ in range(10):  # RK4 with the command held (zero-order hold)
            k1 = rhs(x, u)
            k2 = rhs(x + h / 2 * k1, u)
            k3 = rhs(x + h / 2 * k2, u)
            k4 = rhs(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(ts), np.array(errs), np.array(us), outs


# ----------------------------------------------------------------------------- config / API
def test_config_defaults_are_the_thesis_values():
    """Defaults are the thesis' (and the contract's) values plus the sign-projection guard
    (deviation 14), which "the thesis' values" turn off; the tuned profile changes only the
    fields it names (docs/controller.md, deviations 10-12 and 15); "the law as printed" also
    switches off the s_c feedback, the reference lead and tan w (deviations 5, 6, 2)."""
    assert THESIS_VALUES == {"I": 0.1, "kite_mass": 20.0, "estimator_error": "interpolated",
                             "preview_horizon": 0.0, "sign_projection": False}
    assert TUNED_VALUES == {"I": 2.0, "estimator_error": "end", "preview_horizon": 2.0}
    d = AdaptiveControllerConfig(**TUNED_VALUES)
    assert (d.I, d.estimator_error, d.sign_projection, d.preview_horizon) == (2.0, "end", True, 2.0)
    c = AdaptiveControllerConfig()
    assert c.sign_projection and (c.weight_floor, c.weight_ceiling, c.cross_weight_bound) == (0.2, 5.0, 0.5)
    assert dataclasses.replace(c, sign_projection=False) == AdaptiveControllerConfig(**THESIS_VALUES)
    c = dataclasses.replace(c, sign_projection=False)
    assert (c.K, c.P, c.I, c.Gamma) == (3.0, 0.1, 0.1, 1e5)
    assert (c.kite_mass, c.kite_area, c.air_density) == (20.0, 11.0, 1.225)
    assert dataclasses.replace(d, **THESIS_VALUES) == c
    assert (c.steering_limit, c.steering_rate_limit, c.rate) == (0.015, 0.05, 10.0)
    printed = AdaptiveControllerConfig(**PRINTED_LAW_VALUES)
    assert dataclasses.replace(c, path_length_gain=0.0, reference_lead=0.0, sphere_term="thesis") == printed
    assert (c.path_length_gain, c.reference_lead, c.sphere_term) == (1.0, 0.5, "exact")
    assert (c.reference_azimuth, c.reference_elevation) == (0.0, pytest.approx(math.radians(30)))
    assert (c.spline_order, c.spline_knots, c.remedy, c.adaptation_delay) == (3, 21, "modified_dead_zone", 10.0)
    assert c.initial_cy == pytest.approx(6.3025, abs=1e-4) and c.initial_cx == c.initial_cz == 0.0
    assert (c.measurement_timeout, c.on_stale) == (0.5, "hold")
    assert AdaptiveControllerConfig.section == PIControllerConfig.section == "controller"


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"controller\.K = -1"):
        AdaptiveControllerConfig(K=-1.0)
    with pytest.raises(ConfigError, match=r"controller\.remedy"):
        AdaptiveControllerConfig(remedy="magic")
    with pytest.raises(ConfigError, match="unknown key 'gain'"):
        make_controller("adaptive", {"gain": 1.0})
    with pytest.raises(ConfigError, match="measurement_timeout"):
        AdaptiveControllerConfig(measurement_timeout=0.05)
    with pytest.raises(ConfigError, match="projection_bound"):
        AdaptiveControllerConfig(remedy="projection", projection_bound=1.0)
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("mpc", {})


def test_factory_and_reset():
    c = make_controller("adaptive", {"Gamma": 1e3, "initial_weight_scale": 0.5})
    assert isinstance(c, AdaptiveController)
    assert c.estimator.weights[1, 0] == pytest.approx(0.5 * DEFAULT_CY)
    assert make_controller("pi", None).name == "pi"
    _, _, _, outs = fly_toy(c, duration=2.0)
    assert c.steering != 0.0
    c.reset()
    assert c.steering == 0.0 and np.all(c.estimator.weights[1] == 0.5 * DEFAULT_CY)
    out = outs[-1]
    assert isinstance(out, ControllerOutput) and out.ok
    assert set(out.tracking_values()) >= {"tracking_error", "modified_tracking_error", "turning_angle",
                                         "reference_turning_angle", "signed_tracking_error",
                                         "corrected_path_length"}
    assert out.weights.shape == (3, 22)


# ----------------------------------------------------------------------------- λ_i, ũ0
def test_sensitivities_of_the_point_mass_model():
    m = sphere_measurement(0, 0.1, 0.5, 0.3, 0.1)
    k = geo.sample_kinematics(m.position.tolist(), m.velocity.tolist(), m.acceleration.tolist())
    va = float(np.linalg.norm(m.apparent_wind))
    lam, axes = sensitivities(k, tuple(m.attitude.tolist()), va, 20.0, 11.0, 1.225)
    # body y = J T (left), so only λ_y is non-zero: ρ v_a² S / (2 m r |γ̇|)
    assert lam[1] == pytest.approx(1.225 * va**2 * 11.0 / (2 * 20.0 * 300.0 * 0.1), rel=1e-9)
    assert abs(lam[0]) < 1e-9 and abs(lam[2]) < 1e-9
    # B u equals the model's extra turning rate κ_g |γ̇|
    assert lam[1] * DEFAULT_CY * 0.01 == pytest.approx(toy_curvature(0.01, 300.0, DEFAULT_CY, 20.0, 11.0, 1.225) * 0.1)


def test_control_increment_makes_de_dt_minus_K_e():
    P, I, K, f, thr, mur, e, B = 0.1, 0.1, 3.0, 0.4, -0.2, 0.01, 0.02, 60.0
    du = control_increment(P, I, K, f, thr, mur, e, B)
    de_dt = P * (f + B * du - thr) + I * mur
    assert de_dt == pytest.approx(-K * e)


# ----------------------------------------------------------------------------- Lyapunov (scripted (4.6))
def scripted_closed_loop(limit=None, Gamma=1e5, duration=4.0, dt=1e-3):
    """Integrate dθ/dt = f(t) + B(t) ũ with B = Σ λ_i(t) w_i·b(u*) and unknown constant w_i."""
    P, I, K = 0.1, 0.1, 3.0
    spline = UniformBSpline(-LIM, LIM)
    u_star = 0.0023
    j, c = spline.active(u_star)
    b = spline.basis(u_star)
    w_true = np.array([spline.fit(lambda x: 0.5 + 10 * x), spline.fit(lambda x: 6.3 - 50 * x),
                       spline.fit(lambda x: 0.2)])
    est = WeightEstimator(spline, (0.0, 4.0, 0.0), Gamma=Gamma, P=P, K=K, remedy="none", substeps=4)
    lam = lambda t: np.array([2 + math.sin(t), 10 + 2 * math.cos(0.7 * t), 1 + 0.5 * math.sin(1.3 * t)])  # noqa
    f = lambda t: 0.5 * math.sin(0.9 * t)  # noqa: E731
    th_t = lambda t: 0.3 * math.sin(0.5 * t)  # noqa: E731
    th_t_rate = lambda t: 0.15 * math.cos(0.5 * t)  # noqa: E731
    mu = lambda t: 0.01 * math.sin(0.3 * t)  # noqa: E731
    mu_rate = lambda t: 0.003 * math.cos(0.3 * t)  # noqa: E731
    B_true = lambda t: float(lam(t) @ (w_true @ b))  # noqa: E731
    theta = 0.2
    err = lambda t, th: P * (th - th_t(t)) + I * mu(t)  # noqa: E731
    V, dissipation, ts = [], [], []
    for k in range(int(round(duration / dt))):
        t = k * dt
        e = err(t, theta)
        b_hat = float(lam(t) @ (est.weights @ b))
        du0 = control_increment(P, I, K, f(t), th_t_rate(t), mu_rate(t), e, b_hat)
        du = du0 if limit is None else max(-limit, min(limit, du0))
        em = e - est.zeta
        V.append(0.5 * em**2 + 0.5 / Gamma * np.sum((est.weights - w_true) ** 2))
        dissipation.append(K * em**2)
        ts.append(t)
        # plant over the step (Simpson), command held
        rate = lambda tt: f(tt) + B_true(tt) * du  # noqa: E731
        theta += dt / 6 * (rate(t) + 4 * rate(t + dt / 2) + rate(t + dt))
        est.integrate(dt, e, err(t + dt, theta), tuple(lam(t)), tuple(lam(t + dt)), du, du0, j, c)
    return np.array(ts), np.array(V), np.array(dissipation)


def test_lyapunov_decrease_rate_is_minus_K_e_squared():
    t, V, diss = scripted_closed_loop()
    dt = t[1] - t[0]
    assert np.all(np.diff(V) < 1e-12)  # decreasing up to round-off once e ≈ 0
    expected = np.cumsum(diss[:-1]) * dt
    drop = V[0] - V[1:]
    assert drop[-1] > 0.5 * 0.02**2  # more than ½e(0)²: the weight errors shrink too
    assert np.max(np.abs(drop - expected)) < 0.01 * drop[-1]
    # and pointwise: (V_{k+1} − V_k)/dt ≈ −K e_k²
    rate = np.diff(V) / dt
    assert np.max(np.abs(rate + diss[:-1])) < 0.02 * np.max(diss)


def test_modified_lyapunov_decreases_with_actuator_limits():
    t, V, diss = scripted_closed_loop(limit=0.004)
    dt = t[1] - t[0]
    assert np.all(np.diff(V) < 1e-12)
    expected = np.cumsum(diss[:-1]) * dt
    drop = V[0] - V[1:]
    assert drop[-1] > 0.5 * 0.02**2
    assert np.max(np.abs(drop - expected)) < 0.01 * drop[-1]


# ----------------------------------------------------------------------------- estimator integration
def full_estimator_ode(est, dt, e0, e1, lam0, lam1, du, du0, u_star):
    """Reference solution of (4.15)/(4.16) with all weights, Radau, tight tolerances."""
    b = est.spline.basis(u_star)
    P, K, G = est.P, est.K, est.Gamma

    def rhs(t, y):
        tau = t / dt
        lam = np.asarray(lam0) + (np.asarray(lam1) - np.asarray(lam0)) * tau
        e = e0 + (e1 - e0) * tau
        w = y[:-1].reshape(3, -1)
        zeta = y[-1]
        b_hat = lam @ (w @ b)
        dw = G * (e - zeta) * P * du * np.outer(lam, b)
        return np.concatenate((dw.ravel(), [-K * zeta + P * b_hat * (du - du0)]))

    y0 = np.concatenate((est.weights.ravel(), [est.zeta]))
    sol = solve_ivp(rhs, (0, dt), y0, method="Radau", rtol=1e-11, atol=1e-13)
    return sol.y[:-1, -1].reshape(3, -1), sol.y[-1, -1]


@pytest.mark.parametrize("du,du0,e0,e1", [(0.004, 0.004, 0.03, 0.01), (0.005, 0.02, 0.05, 0.04),
                                          (-0.005, 0.01, -0.02, 0.03)])
@pytest.mark.parametrize("substeps,tolerance", [(8, 1e-2), (64, 2e-4)])
def test_implicit_estimator_step_matches_a_stiff_solver(du, du0, e0, e1, substeps, tolerance):
    """Trapezoidal rule in the reduced variables: second order, exact structure."""
    spline = UniformBSpline(-LIM, LIM)
    est = WeightEstimator(spline, (0.3, 5.0, -0.2), Gamma=1e5, P=0.1, K=3.0, remedy="none", substeps=substeps)
    est.zeta = 0.002
    u_star = -0.0041
    j, c = spline.active(u_star)
    lam0, lam1 = (1.0, 12.0, -0.5), (1.5, 9.0, 0.5)
    w_ref, z_ref = full_estimator_ode(est, 0.1, e0, e1, lam0, lam1, du, du0, u_star)
    est.integrate(0.1, e0, e1, lam0, lam1, du, du0, j, c)
    change = np.max(np.abs(w_ref - np.array([[0.3], [5.0], [-0.2]])))
    assert change > 1e-3
    assert np.max(np.abs(est.weights - w_ref)) < tolerance * change
    assert est.zeta == pytest.approx(z_ref, rel=tolerance, abs=1e-9)
    # only the active block moved
    moved = np.flatnonzero(np.any(est.weights != np.array([[0.3], [5.0], [-0.2]]), axis=0))
    assert set(moved) <= set(range(j, j + 3))


# ----------------------------------------------------------------------------- remedies (§5.5)
def estimator(remedy, **kw):
    spline = UniformBSpline(-LIM, LIM)
    return WeightEstimator(spline, (0.0, 6.3, 0.0), Gamma=1e5, P=0.1, K=3.0, remedy=remedy, **kw)


def drive(est, e, du, n=10, dt=0.1, lam=(0.0, 10.0, 0.0), du0=None):
    """n intervals with constant data; returns the weights of the C_y network."""
    j, c = est.spline.active(0.0)
    for _ in range(n):
        est.integrate(dt, e, e, lam, lam, du, du if du0 is None else du0, j, c)
    assert np.all(est.weights[0] == 0.0) and np.all(est.weights[2] == 0.0)  # λ_x = λ_z = 0
    return est.weights[1]


def test_dead_zone_freezes_weights_inside_and_adapts_outside():
    est = estimator("dead_zone", dead_zone_width=0.01)
    assert np.all(drive(est, 0.005, 0.003) == 6.3)
    assert np.any(drive(est, 0.02, 0.003) != 6.3)


def test_modified_dead_zone_adapts_while_the_command_moves_fast():
    est = estimator("modified_dead_zone", dead_zone_width=0.01, dead_zone_rate_threshold=0.01)
    assert np.all(drive(est, 0.005, 0.0005) == 6.3)  # |du/dt| = 0.005 rad/s: dead zone active
    w = drive(est, 0.005, 0.002)  # |du/dt| = 0.02 rad/s: adapts although |e_m| < D
    assert np.any(w != 6.3)
    assert np.all(w >= 6.3)  # e λ ũ b > 0: the estimate grows


def test_projection_keeps_weights_within_the_bound():
    est = estimator("projection", projection_bound=6.5)
    w = drive(est, 0.05, 0.005, n=50)
    assert np.max(np.abs(w)) <= 6.5
    assert np.max(w) == pytest.approx(6.5)
    free = drive(estimator("none"), 0.05, 0.005, n=50)
    assert np.max(free) > 6.5


def test_sign_projection_keeps_the_side_force_estimate_on_its_side_of_zero():
    """e λ ũ < 0 drives the C_y weights down; without the guard they cross zero (the turbulent
    crashes of docs/controller.md, deviation 14), with it they stop at weight_floor × 6.3, and
    the cross networks stay within ±cross_weight_bound × 6.3."""
    free = drive(estimator("none"), -0.05, 0.005, n=50)
    assert np.min(free) < 0.0
    est = estimator("none", sign_bounds=(0.2, 5.0, 0.5))
    w = drive(est, -0.05, 0.005, n=50)
    assert np.min(w) == pytest.approx(0.2 * 6.3) and np.all(w >= 0.2 * 6.3 - 1e-12)
    up = drive(estimator("none", sign_bounds=(0.2, 5.0, 0.5)), 0.05, 0.005, n=200)
    assert np.max(up) == pytest.approx(5.0 * 6.3)
    cross = estimator("none", sign_bounds=(0.2, 5.0, 0.5))
    j, c = cross.spline.active(0.0)
    for _ in range(50):
        cross.integrate(0.1, 0.05, 0.05, (10.0, 0.0, -10.0), (10.0, 0.0, -10.0), 0.005, 0.005, j, c)
    assert np.max(np.abs(cross.weights[[0, 2]])) == pytest.approx(0.5 * 6.3)
    assert estimator("none", sign_bounds=(0.2, 5.0, 0.5)).bounds is not None
    spline = UniformBSpline(-LIM, LIM)  # no known sign: no bounds
    assert WeightEstimator(spline, (0.0, 0.0, 0.0), Gamma=1e5, P=0.1, K=3.0, sign_bounds=(0.2, 5, 0.5)).bounds is None


def test_sigma_modification_leaks_towards_zero():
    est = estimator("sigma_modification", sigma_leakage=1e-6)  # Γ L = 0.1 /s
    w = drive(est, 0.0, 0.0, n=100)  # 10 s with no excitation
    assert np.allclose(w, 6.3 * math.exp(-1.0), rtol=1e-3)


def test_e_modification_leaks_in_proportion_to_the_error():
    est = estimator("e_modification", e_leakage=1e-4)  # Γ L |e_m| = 0.1 /s at |e_m| = 0.01
    w = drive(est, 0.01, 0.0, n=100)
    assert np.allclose(w, 6.3 * math.exp(-1.0), rtol=1e-3)
    assert np.all(drive(estimator("e_modification", e_leakage=1e-4), 0.0, 0.0, n=10) == 6.3)


def test_hold_off_integrates_zeta_only():
    est = estimator("none")
    j, c = est.spline.active(0.0)
    est.integrate(0.1, 0.02, 0.02, (0, 10, 0), (0, 10, 0), 0.002, 0.01, j, c, adapt=False)
    assert np.all(est.weights[1] == 6.3) and est.zeta != 0.0


def test_adaptation_starts_after_the_delay():
    c = make_controller("adaptive", {**TUNED_VALUES, "adaptation_delay": 5.0, "remedy": "none", "kite_mass": 10.0})
    _, _, _, outs = fly_toy(c, duration=8.0, mass=10.0, cy=0.7 * DEFAULT_CY)
    before = [o.weights[1] for o in outs if o.stamp_ns <= 5.0e9]
    assert all(np.all(w == DEFAULT_CY) for w in before)
    assert np.any(outs[-1].weights[1] != DEFAULT_CY)


# ----------------------------------------------------------------------------- guards
def controller(**kw):
    return make_controller("adaptive", kw)


def assert_safe(out, c):
    assert math.isfinite(out.steering) and abs(out.steering) <= c.config.steering_limit
    assert np.all(np.isfinite(out.reference)) and np.linalg.norm(out.reference) == pytest.approx(1.0)


def test_guards_hold_a_finite_command_and_say_why():
    c = controller()
    good = sphere_measurement(0, 0.0, 0.5, 0.5, 0.1)
    assert c.update(good).ok
    cases = {
        "non_finite_input": MeasurementSet(int(1e8), good.position * np.nan, good.velocity, good.acceleration,
                                           good.apparent_wind, good.attitude),
        "bad_attitude": MeasurementSet(int(2e8), good.position, good.velocity, good.acceleration,
                                       good.apparent_wind, 2 * good.attitude),
        "path_speed_zero": MeasurementSet(int(3e8), good.position, good.position * 1e-9, good.acceleration,
                                          good.apparent_wind, good.attitude),
        "at_pole": MeasurementSet(int(4e8), np.array([0.0, 0.0, 300.0]), good.velocity, good.acceleration,
                                  good.apparent_wind, good.attitude),
        "zero_radius": MeasurementSet(int(5e8), np.zeros(3), good.velocity, good.acceleration,
                                      good.apparent_wind, good.attitude),
    }
    for reason, m in cases.items():
        u_before = c.steering
        out = c.update(m)
        assert out.status == reason
        assert out.steering == u_before
        assert_safe(out, c)
    out = c.update(MeasurementSet(int(5e8), *[getattr(good, f) for f in
                                              ("position", "velocity", "acceleration", "apparent_wind", "attitude")]))
    assert out.status == "non_monotonic_stamp"


def test_zero_control_derivatives_fail_the_geometric_condition():
    c = controller(initial_cy=0.0)
    out = c.update(sphere_measurement(0, 0.0, 0.5, 0.5, 0.1))
    assert out.status == "geometric_condition" and out.steering == 0.0
    # a control derivative along body z (= the radial direction here) is parallel to r
    c = controller(initial_cy=0.0, initial_cz=5.0)
    assert c.update(sphere_measurement(0, 0.0, 0.5, 0.5, 0.1)).status == "geometric_condition"
    # along body x (the direction of flight) it is tangential but does not turn: B̂ = 0
    c = controller(initial_cy=0.0, initial_cx=5.0)
    assert c.update(sphere_measurement(0, 0.0, 0.5, 0.5, 0.1)).status == "control_effectiveness_zero"


def test_stale_measurements_hold_or_go_neutral():
    for mode, expect_zero in (("hold", False), ("neutral", True)):
        c = controller(on_stale=mode)
        _, _, us, _ = fly_toy(c, duration=3.0)
        u = c.steering
        assert u != 0.0
        last = 29 * 10**8
        assert c.stale(last + 10**8).ok  # not stale yet
        out = c.stale(last + 10**9)
        assert out.status == "stale"
        assert abs(out.steering) <= abs(u)
        for k in range(2, 20):
            out = c.stale(last + k * 10**9)
        assert (out.steering == 0.0) == expect_zero
        # measurements resume after the gap: the reference is re-acquired
        assert c.update(sphere_measurement(last + 30 * 10**9, 0.05, 0.55, 0.3, 0.1)).ok


def test_random_inputs_never_break_the_limits():
    rng = np.random.default_rng(7)
    c = controller(remedy="none")
    u_prev, t_prev = 0.0, None
    for k in range(3000):
        stamp = k * 10**8 + int(rng.integers(-3 * 10**7, 3 * 10**7))
        choice = rng.random()
        r = rng.normal(size=3) * 300
        r[2] = abs(r[2])
        vals = [r, rng.normal(size=3) * 30, rng.normal(size=3) * 50, rng.normal(size=3) * 30, rng.normal(size=4)]
        vals[4] /= np.linalg.norm(vals[4])
        if choice < 0.05:
            vals[int(rng.integers(0, 5))][0] = rng.choice([np.nan, np.inf, 1e308])
        elif choice < 0.08:
            vals[4] = vals[4] * 3
        out = c.update(MeasurementSet(stamp, *vals))
        assert math.isfinite(out.steering) and abs(out.steering) <= LIM + 1e-15
        if t_prev is not None and out.stamp_ns > t_prev:
            assert abs(out.steering - u_prev) <= 0.05 * min((out.stamp_ns - t_prev) * 1e-9, 0.5) + 1e-12
        assert np.all(np.isfinite(out.reference))
        if out.status != "non_monotonic_stamp":
            u_prev, t_prev = out.steering, out.stamp_ns


# ----------------------------------------------------------------------------- closed loop (toy kite)
def test_tracks_the_figure_eight_with_exact_estimates():
    c = make_controller("adaptive", {**TUNED_VALUES, "kite_mass": 10.0})
    t, err, u, outs = fly_toy(c, duration=60.0)
    late = t >= 20.0
    assert all(o.ok for o in outs)
    assert err[late].mean() < 3e-4 and err[late].max() < 1e-3
    assert np.max(np.abs(u)) <= LIM
    assert np.max(np.abs(np.diff(u))) <= 0.005 + 1e-15
    assert outs[-1].corrected_path_length > 4.5  # more than three figure eights


def test_thesis_as_printed_tracks_worse():
    """path_length_gain = 0 and reference_lead = 0 reproduce (4.10)/Def. 4.2.1 literally."""
    c = make_controller("adaptive", {"kite_mass": 10.0, "I": 0.1, "path_length_gain": 0.0, "reference_lead": 0.0})
    t, err, _, _ = fly_toy(c, duration=60.0)
    assert 2e-3 < err[t >= 20.0].mean() < 0.01


@pytest.mark.parametrize("scale", [0.5, 2.0])
def test_tracks_with_wrong_estimates(scale):
    c = make_controller("adaptive", {**TUNED_VALUES, "kite_mass": 10.0, "initial_weight_scale": scale})
    t, err, u, outs = fly_toy(c, duration=60.0)
    assert err[t >= 20.0].mean() < 5e-3
    assert np.max(np.abs(u)) <= LIM


def test_acquires_the_reference_anywhere_near_the_figure_eight():
    """Acquired where it is (acquire_move_distance out of reach; the starts are 0.03-0.04
    from the curve): the kite steers onto it. With the default, the curve is moved through
    the kite and carried home (tests/test_reference_move.py): it ends on the same curve."""
    for start in ((-0.2, math.radians(33), 2.0), (0.25, math.radians(27), -1.5)):
        for moved in (False, True):
            c = make_controller("adaptive", {**TUNED_VALUES, "kite_mass": 10.0,
                                             **({} if moved else {"acquire_move_distance": 10.0})})
            t, err, _, outs = fly_toy(c, duration=40.0, start=start)
            first = outs[0]
            assert abs(first.turning_angle - first.reference_turning_angle) <= math.pi
            assert c.acquisition_moves == int(moved)
            assert (err[0] < 1e-12) if moved else (0.02 < err[0] < 0.05)
            assert not c.reference_moving and (c.reference.azimuth, c.reference.elevation) == (0.0, math.radians(30))
            assert err[t >= 20.0].mean() < 1e-3


# ----------------------------------------------------------------------------- preview (deviation 15)
class _ConstantTurn:
    """A stand-in reference that turns at a constant rate with a fixed heading."""

    def __init__(self, rate, heading):
        self.rate, self.heading = rate, heading

    def dtheta_ds(self, s):
        return self.rate

    def theta(self, s):
        return self.heading


def _preview_state(theta, cos_w=math.cos(math.radians(30)), speed=0.08, rho=300.0, f=0.4, b=70.0, u=0.005):
    kin = type("Kin", (), dict(speed=speed, rho=rho, cos_w=cos_w))()
    smp = type("Smp", (), dict(kin=kin, theta=theta, theta_rate=f, s_c=0.3, dt=0.1))()
    ctl = AdaptiveController(AdaptiveControllerConfig(preview_horizon=2.0))
    ctl._b_hat, ctl._u, ctl._q = b, u, speed
    return ctl, smp


def test_turn_shortfall_is_the_reference_rate_beyond_the_reachable_band_integrated():
    """Reachable now: f + B̂(±0.015 − u*) = 0.4 + 70 (0.015 − 0.005) = 1.1 rad/s at most. A reference
    turning at 1.5 rad/s (ds_c/dt·dθ_t/ds) for the 2-s horizon falls 0.4 rad/s short: 0.8 rad; on the
    reachable side nothing is short; with the heading reversed ahead (θ_t = π against θ = 0) gravity's
    share −g cos w cos θ / v adds 2 g cos w / v to what is reachable."""
    ctl, smp = _preview_state(theta=0.0)
    q = smp.kin.speed
    ctl.reference = _ConstantTurn(1.5 / q, 0.0)
    assert ctl._turn_shortfall(smp) == pytest.approx(0.8, rel=1e-12)
    ctl.reference = _ConstantTurn(0.9 / q, 0.0)
    assert ctl._turn_shortfall(smp) == 0.0
    lo = 0.4 + 70.0 * (-0.015 - 0.005)  # −1.0 rad/s
    ctl.reference = _ConstantTurn(-1.25 / q, 0.0)
    assert ctl._turn_shortfall(smp) == pytest.approx(2.0 * (-1.25 - lo), rel=1e-12)
    gk = 9.81 * smp.kin.cos_w / (smp.kin.speed * smp.kin.rho)  # 0.354 rad/s
    ctl.reference = _ConstantTurn(1.5 / q, math.pi)
    assert ctl._turn_shortfall(smp) == 0.0  # 1.5 < 1.1 + 2 gk
    ctl.reference = _ConstantTurn(2.5 / q, math.pi)
    assert ctl._turn_shortfall(smp) == pytest.approx(2.0 * (2.5 - 1.1 - 2.0 * gk), rel=1e-12)
    ctl._b_hat = math.nan  # no estimate yet: no preview
    assert ctl._turn_shortfall(smp) == 0.0


def test_preview_moves_the_turning_angle_target_ahead_by_its_shortfall():
    ctl, smp = _preview_state(theta=0.0)
    smp.theta_ref, smp.mu, smp.mu_rate = 0.1, 0.002, 0.0
    e0, _ = ctl._error(smp)
    ctl._preview = 0.3
    e1, _ = ctl._error(smp)
    assert e1 == pytest.approx(e0 - ctl.config.P * 0.3, rel=1e-12)
    assert AdaptiveControllerConfig().preview_horizon == 0.0 and TUNED_VALUES["preview_horizon"] == 2.0


# ----------------------------------------------------------------------------- dead-time compensation
class _Smp:
    """The three quantities the dead-time compensation reads from a sample."""

    def __init__(self, stamp_ns, theta_rate, theta_ref_rate):
        self.stamp_ns, self.theta_rate, self.theta_ref_rate = stamp_ns, theta_rate, theta_ref_rate


def test_dead_time_compensation_by_hand():
    """D = 0.25 s, B̂ = 40 rad/s per rad, P = 0.1. At t = 10 s the sample shows u_t = 0.002
    (acting since 9.95 s); in flight: 0.003 from 10.00 s (its very stamp: not in the sample),
    0.004 from 10.05 s, 0.005 from 10.15 s, u* = 0.006 from 10.25 s. de/dt under
    u_t is P (f − θ̇_t) + Iμ̇ = 0.1·(0.3 − 0.2) + 0.002 = 0.012 /s, and each in-flight command
    adds P B̂ (u − u_t) while it acts."""
    ctrl = AdaptiveController(AdaptiveControllerConfig(dead_time=0.25))
    t = 10_000_000_000
    ctrl._in_flight.extend([(t - 50_000_000, 0.002), (t, 0.003), (t + 50_000_000, 0.004), (t + 150_000_000, 0.005),
                            (t + 250_000_000, 0.006)])
    ctrl._u_effective = 0.001
    # 0.003 acts at the sample's very stamp: not in the sample yet, it acts over (t, t + 50 ms]
    rate, e_pred = ctrl._compensate(_Smp(t, 0.3, 0.2), 0.01, 0.002, 40.0, 0.006)
    assert ctrl._u_effective == 0.002 and len(ctrl._in_flight) == 4
    assert rate == pytest.approx(0.3 + 40.0 * (0.006 - 0.002), rel=1e-12)
    drift = 0.012
    expected = (0.01 + (drift + 0.1 * 40 * 0.001) * 0.05 + (drift + 0.1 * 40 * 0.002) * 0.1
                + (drift + 0.1 * 40 * 0.003) * 0.1)
    assert e_pred == pytest.approx(expected, rel=1e-12)


def _delayed_scripted_loop(dead_time: float, compensate: bool, duration: float = 8.0):
    """dθ/dt = f(t) + B u(t), B exact and known, the command of the sample at t_k acting from
    t_k + D (a pure dead time); samples every 0.1 s show θ, dθ/dt at that instant. Returns
    |e| at the samples."""
    P, I, K, B = 0.1, 0.1, 3.0, 40.0
    ctrl = AdaptiveController(AdaptiveControllerConfig(dead_time=dead_time if compensate else 0.0))
    f = lambda t: 0.05 * math.sin(0.9 * t)  # noqa: E731
    th_t_rate = lambda t: 0.15 * math.cos(0.5 * t)  # noqa: E731
    th_t = lambda t: 0.3 * math.sin(0.5 * t)  # noqa: E731
    dt, sub = 0.1, 100
    theta, u_star = 0.2, 0.0
    acting = [(-1.0, 0.0)]  # (time it acts, u)
    out = []
    for k in range(int(round(duration / dt))):
        t = k * dt
        # the sample at t is taken before a command acting at t is applied (as in the lockstep sim)
        u_now = [u for ts, u in acting if ts < t - 1e-9][-1]
        e = P * (theta - th_t(t))
        smp = _Smp(round(t * 1e9), f(t) + B * u_now, th_t_rate(t))
        if compensate:
            rate, e_act = ctrl._compensate(smp, e, 0.0, B, u_star)
        else:
            rate, e_act = smp.theta_rate, e
        u_star = u_star + control_increment(P, I, K, rate, smp.theta_ref_rate, 0.0, e_act, B)
        acting.append((t + dead_time, u_star))
        if compensate:
            ctrl._in_flight.append((round((t + dead_time) * 1e9), u_star))
        out.append(abs(e))
        for i in range(sub):  # the plant over the sample interval, the commands as they act
            tau = t + i * dt / sub
            u = [u for ts, u in acting if ts <= tau + 1e-9][-1]
            theta += (f(tau) + B * u) * dt / sub
    return np.array(out)


@pytest.mark.parametrize("dead_time", [0.3, 0.5])
def test_dead_time_compensation_restores_the_undelayed_decay_on_a_scripted_system(dead_time):
    """With an exact model (the Smith-predictor case) the compensated law brings e from 0.02
    down to the lag error of following a moving target with a dead time (≤ 0.0011 over the
    last second; 4.4e-5 without dead time); uncompensated, the sampled law, which assumes each
    increment acts at once, stacks increments during the dead time and diverges."""
    ideal = _delayed_scripted_loop(0.0, False)
    comp = _delayed_scripted_loop(dead_time, True)
    plain = _delayed_scripted_loop(dead_time, False)
    assert ideal[-10:].max() < 1e-4
    assert comp[-10:].max() < 0.0011 * dead_time / 0.5 + 1e-4 and comp[20:].max() < 0.1 * comp[0]
    assert plain[-10:].max() > 1.0


def _closed_loop_j(latency: float, dead_time: float, duration: float = 60.0, **sensors) -> float:
    from kite_sim.runner import ClosedLoop, SimulationConfig

    cfg = SimulationConfig.from_dict({"simulation": {"duration": duration},
                                      "sensors": {"latency": latency, **sensors},
                                      "controller": {"dead_time": dead_time}})
    return ClosedLoop(cfg).run().summary()["mean_tracking_error"]


def test_dead_time_compensation_in_the_closed_loop():
    """Calm air, 300 ms measurement latency: the compensated law (through update(), the limits
    and the estimator feed) tracks at least twice as well as the plain one; with 50 Hz sensors
    the estimator is fed by the actual interval, not the nominal 10 Hz period."""
    plain = _closed_loop_j(0.3, 0.0)
    compensated = _closed_loop_j(0.3, 0.3)
    assert compensated < 0.5 * plain
    assert _closed_loop_j(0.2, 0.2, rate=50.0) < 0.6 * _closed_loop_j(0.2, 0.0, rate=50.0)


def test_a_neutral_watchdog_command_counts_as_in_flight_until_it_acts():
    """on_stale = neutral ramps u during a gap; the first samples after the gap were taken
    before that command acted, so they must be read against the command before it."""
    ctrl = AdaptiveController(AdaptiveControllerConfig(dead_time=0.2, on_stale="neutral"))
    for k in range(60):
        ctrl.update(circle_set(k))
    u_before = ctrl.steering
    ctrl._u = u_before = 0.01  # a command far from neutral, as after a turn
    ctrl._in_flight.clear()
    ctrl._u_effective = u_before
    t_gap = circle_set(60).stamp_ns + 600_000_000
    out = ctrl.stale(t_gap)
    assert out.status == "stale" and out.steering != u_before
    assert ctrl._in_flight[-1] == (t_gap, out.steering)
    ctrl.update(circle_set(0, stamp=t_gap - 100_000_000))  # sampled before the watchdog command acted
    assert ctrl._u_effective == u_before


def test_a_rebuilt_law_takes_over_the_commands_in_flight():
    """continue_flight: the new law's view of the flight at the handover stamp is the old
    law's (the command in effect and each (time, command) still to act), and it answers
    otherwise than a law that takes the last command as acting; commands beyond the limit
    are clipped, non-finite ones dropped, and without a dead time nothing is taken."""
    cfg = AdaptiveControllerConfig(dead_time=0.3, steering_limit=0.1, steering_rate_limit=1.0)
    old = AdaptiveController(cfg)
    for k in range(4):
        old.update(circle_set(k))
    stamp = circle_set(3).stamp_ns
    effective, in_flight = old.commands_in_flight(stamp)
    assert len(in_flight) == 4 and effective == 0.0
    new = AdaptiveController(cfg)
    new.continue_from(old.steering)
    new.continue_flight(effective, in_flight)
    assert new.commands_in_flight(stamp) == (effective, in_flight)
    blind = AdaptiveController(cfg)  # takes the last command as acting already
    blind.continue_from(old.steering)
    assert blind.commands_in_flight(stamp) == (old.steering, [])
    assert [new.update(circle_set(k)).steering for k in range(4, 8)] != [blind.update(circle_set(k)).steering
                                                                          for k in range(4, 8)]
    odd = AdaptiveController(cfg)
    odd.continue_flight(0.5, [(stamp + 1, 0.2), (stamp + 2, math.nan), (stamp + 3, -0.05)])
    assert odd.commands_in_flight(stamp) == (0.1, [(stamp + 1, 0.1), (stamp + 3, -0.05)])
    plain = AdaptiveController(AdaptiveControllerConfig())
    plain.continue_from(0.01)
    plain.continue_flight(0.0, [(stamp, 0.005)])
    assert plain.commands_in_flight(stamp) == (0.01, [])


def test_the_neutral_ramp_starts_when_the_data_go_stale():
    """on_stale = neutral ramps at the rate limit from the instant the data went stale: counted
    from the last command, the first stale command made up the whole timeout at once
    (0.05 rad/s × 0.5 s = 0.025 rad, more than the ±0.015 range: a step to neutral; a review)."""
    c = controller(on_stale="neutral")
    fly_toy(c, duration=3.0)
    u = c.steering
    assert abs(u) > 0.004
    last = 29 * 10**8
    timeout = c.config.measurement_timeout
    rate = c.config.steering_rate_limit
    first = last + int(timeout * 1e9) + 50_000_000  # one watchdog period after it went stale
    out = c.stale(first)
    assert out.status == "stale"
    assert abs(u - out.steering) == pytest.approx(rate * 0.05, abs=1e-12)
    out2 = c.stale(first + 50_000_000)
    assert abs(out.steering - out2.steering) == pytest.approx(rate * 0.05, abs=1e-12)


@pytest.mark.parametrize("remedy, leakage", [("sigma_modification", {"sigma_leakage": 1e-6}),
                                             ("e_modification", {"e_leakage": 1e-4})])
def test_no_leakage_while_adaptation_is_off(remedy, leakage):
    """The σ- and e-modification's leakage is part of the update law: while adaptation is off
    (the hold-off, a preview's or a supervisor's correction) the weights stay, as the thesis'
    "adaptivity is switched off" says (it had leaked them on: C_y 6.30 → 5.70 over a 10-s
    hold-off at the default σ leakage; a review). With adaptation on they leak as before."""
    est = estimator(remedy, **leakage)
    j, c = est.spline.active(0.0)
    for _ in range(100):  # 10 s at |e_m| = 0.01 with no excitation, adaptation off
        est.integrate(0.1, 0.01, 0.01, (0, 10, 0), (0, 10, 0), 0.0, 0.0, j, c, adapt=False)
    assert np.all(est.weights[1] == 6.3)
    assert np.allclose(drive(estimator(remedy, **leakage), 0.01, 0.0, n=100), 6.3 * math.exp(-1.0), rtol=1e-3)
