"""Plant physics (thesis §3.1.2, §3.2): each test checks a number the physics fixes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ros_domains import next_domain

from kite_msgs_py.config import ConfigError
from kite_sim import dynamics as dyn
from kite_sim.aero import lift_curve, naca0018_table
from kite_sim.config import (
    InitialStateConfig,
    IntegratorConfig,
    KiteConfig,
    PlantConfig,
    TetherConfig,
)
from kite_sim.plant import KitePlant

G = 9.81


def bare_chain(**tether) -> PlantConfig:
    """Chain with the kite's aerodynamics and the cable drag off, hanging allowed."""
    return PlantConfig(
        kite=KiteConfig(aerodynamics=False),
        tether=TetherConfig(drag=False, **tether),
        ground_contact=False,
    )


def hanging_equilibrium(plant: KitePlant) -> tuple[np.ndarray, np.ndarray]:
    """Analytic static shape of a chain hanging straight down from the anchor.

    Element e carries the weight of every node at and below it, T_e = g Σ_{j≥e} m_j, and
    is stretched by T_e l0_e / k0.
    """
    m = plant.masses
    rest = plant.rest_lengths
    k0 = plant.config.tether.unit_stiffness
    tension = G * np.cumsum(m[::-1])[::-1]
    lengths = rest * (1.0 + tension / k0)
    z = -np.cumsum(lengths)
    return np.column_stack((np.zeros_like(z), np.zeros_like(z), z)), tension


def forces(plant: KitePlant) -> tuple[np.ndarray, np.ndarray]:
    n = plant.node_count
    F = np.empty((n, 3))
    W = np.empty((n, 3))
    aux = np.zeros(7)
    A = np.empty((n, 3))
    seg = plant._last_segment
    plant._p[dyn.P_REST0] = plant.rest_lengths[0]
    plant._p[dyn.P_T_START] = plant.time
    dyn.accelerations(
        plant.time, plant.positions, plant.velocities, n, plant.rest_lengths, plant.masses, plant._p,
        plant._curve.breaks, plant._curve.coefficients, seg.params, seg.gust, F, W, aux, A,
    )
    return F, aux


# ---------------------------------------------------------------------------- tether
def test_hanging_tether_static_equilibrium():
    plant = KitePlant(bare_chain())
    x, tension = hanging_equilibrium(plant)
    plant.set_state(x, np.zeros_like(x))
    F, aux = forces(plant)
    total_weight = G * plant.masses.sum()
    # every node in equilibrium, the anchor carries the whole weight
    assert np.max(np.abs(F)) < 1e-9 * total_weight
    assert aux[2] == pytest.approx(-total_weight, rel=1e-12)
    assert tension[0] == pytest.approx(total_weight, rel=1e-12)
    # total stretch = Σ T_e l0_e / k0
    stretch = -x[-1, 2] - plant.rest_lengths.sum()
    expected = np.sum(tension * plant.rest_lengths) / plant.config.tether.unit_stiffness
    assert stretch == pytest.approx(expected, rel=1e-12)


def test_hanging_tether_settles_to_analytic_stretch():
    plant = KitePlant(bare_chain())
    x_eq, _ = hanging_equilibrium(plant)
    rest = plant.rest_lengths
    x0 = np.column_stack((np.zeros(len(rest)), np.zeros(len(rest)), -np.cumsum(rest)))
    plant.set_state(x0, np.zeros_like(x0))
    for _ in range(100):
        plant.step(0.1)
    assert plant.status == "running"
    assert np.max(np.abs(plant.positions - x_eq)) < 1e-6
    top_tension = -plant.sample().ground_force[2]
    assert top_tension == pytest.approx(G * plant.masses.sum(), rel=1e-6)


def test_series_stiffness_is_unit_stiffness_over_length():
    """Elements of unequal rest length in series: k_σ = k0 / L (§3.2.3)."""
    cfg = PlantConfig(kite=KiteConfig(aerodynamics=False), tether=TetherConfig(drag=False), gravity=0.0)
    plant = KitePlant(cfg)
    rng = np.random.default_rng(1)
    rest = rng.uniform(4.0, 20.0, 25)
    rest *= 300.0 / rest.sum()
    tension = 1234.5
    k0 = cfg.tether.unit_stiffness
    lengths = rest * (1.0 + tension / k0)
    direction = np.array([0.6, 0.0, 0.8])
    x = np.cumsum(lengths)[:, None] * direction
    plant.set_state(x, np.zeros_like(x), rest)
    F, aux = forces(plant)
    assert np.max(np.abs(F[:-1])) < 1e-9 * tension  # interior nodes in equilibrium
    stretch = lengths.sum() - rest.sum()
    k_series = np.linalg.norm(aux[:3]) / stretch
    assert k_series == pytest.approx(k0 / 300.0, rel=1e-12)
    assert np.linalg.norm(F[-1]) == pytest.approx(tension, rel=1e-12)


def mechanical_energy(plant: KitePlant) -> float:
    x, v, m, rest = plant.positions, plant.velocities, plant.masses, plant.rest_lengths
    k0 = plant.config.tether.unit_stiffness
    lengths = np.linalg.norm(np.diff(np.vstack((np.zeros(3), x)), axis=0), axis=1)
    strain = np.clip(lengths - rest, 0.0, None)
    return float(0.5 * np.sum(m * np.sum(v * v, axis=1)) + G * np.sum(m * x[:, 2]) + 0.5 * np.sum(k0 / rest * strain**2))


def test_energy_conserved_without_damping_drag_and_aero():
    cfg = PlantConfig(
        kite=KiteConfig(aerodynamics=False),
        tether=TetherConfig(drag=False, unit_damping=0.0),
        integrator=IntegratorConfig(rtol=1e-10, atol_position=1e-10, atol_velocity=1e-10, max_step=0.01),
        ground_contact=False,
    )
    plant = KitePlant(cfg)
    x_eq, _ = hanging_equilibrium(plant)
    # swing as a pendulum: rigid rotation about the anchor at 0.2 rad/s
    v = 0.2 * np.column_stack((-x_eq[:, 2], np.zeros(len(x_eq)), np.zeros(len(x_eq))))
    plant.set_state(x_eq, v)
    e0 = mechanical_energy(plant)
    kinetic0 = 0.5 * np.sum(plant.masses * np.sum(v * v, axis=1))
    for _ in range(100):
        plant.step(0.1)
    assert plant.status == "running"
    drift = abs(mechanical_energy(plant) - e0)
    # relative to the total mechanical energy, and far below the energy that sloshes
    assert drift / abs(e0) < 1e-5
    assert drift / kinetic0 < 1e-3


# ---------------------------------------------------------------------------- reel-out
def flying_plant(reel_speed: float = 0.0) -> KitePlant:
    plant = KitePlant(PlantConfig(initial=InitialStateConfig(speed=20.0)))
    plant.set_controls(steering=0.01, reel_speed=reel_speed)
    for _ in range(20):
        plant.step(0.1)
    assert plant.status == "running"
    return plant


def upper_end_force(plant: KitePlant, element: int) -> np.ndarray:
    """Force the element exerts on its upper node [N]."""
    x = plant.positions
    lower = x[element - 1] if element > 0 else np.zeros(3)
    d = x[element] - lower
    return -plant.element_tension(element) * d / np.linalg.norm(d)


def test_split_keeps_upper_end_force_and_bookkeeping():
    plant = flying_plant()
    plant._rest[0] = 1.6 * plant.config.tether.element_length  # as if reeled out
    force_before = upper_end_force(plant, 0)
    n, total = plant.node_count, plant.rest_lengths.sum()
    plant.split_ground_element()
    assert plant.node_count == n + 1
    np.testing.assert_allclose(upper_end_force(plant, 1), force_before, rtol=1e-12, atol=0)
    # the lower part carries the same tension (uniform strain)
    assert plant.element_tension(0) == pytest.approx(np.linalg.norm(force_before), rel=1e-10)
    assert plant.rest_lengths.sum() == pytest.approx(total, rel=1e-15)
    mu = plant.config.tether.mass_per_length
    cfg = plant.config
    expected_mass = cfg.kite.mass + cfg.tether.pod_mass + mu * plant.rest_lengths.sum()
    assert plant.masses.sum() + 0.5 * mu * plant.rest_lengths[0] == pytest.approx(expected_mass, rel=1e-14)


def test_merge_keeps_upper_end_tension_and_bookkeeping():
    plant = flying_plant(reel_speed=-3.0)
    nominal = plant.config.tether.element_length
    while plant.rest_lengths[0] > 0.3 * nominal:  # reel in until just above the merge threshold
        plant.step(0.1)
    assert plant.stats.merges == 0 and plant.status == "running"
    tension_before = plant.element_tension(1)
    n, total = plant.node_count, plant.rest_lengths.sum()
    plant.merge_ground_element()
    assert plant.node_count == n - 1
    assert plant.element_tension(0) == pytest.approx(tension_before, rel=1e-12)
    assert plant.rest_lengths.sum() == pytest.approx(total + plant.merge_length_correction, rel=1e-15)
    assert abs(plant.merge_length_correction) < 1e-3  # the strain difference only
    mu = plant.config.tether.mass_per_length
    expected_mass = plant.config.kite.mass + plant.config.tether.pod_mass + mu * plant.rest_lengths.sum()
    assert plant.masses.sum() + 0.5 * mu * plant.rest_lengths[0] == pytest.approx(expected_mass, rel=1e-14)


def test_reel_out_pays_out_length_and_adds_nodes():
    plant = flying_plant(reel_speed=2.0)
    start_length, start_nodes, t0 = plant.tether_length, plant.node_count, plant.time
    for _ in range(100):
        plant.step(0.1)
    assert plant.status == "running"
    assert plant.tether_length == pytest.approx(start_length + 2.0 * (plant.time - t0), rel=1e-12)
    # 20 m paid out at 12 m nominal elements: at least one split
    assert plant.node_count > start_nodes
    assert plant.stats.splits == plant.node_count - start_nodes


def test_constraint_tether_keeps_kite_on_the_sphere():
    cfg = PlantConfig(tether=TetherConfig(model="constraint"), initial=InitialStateConfig(speed=20.0))
    plant = KitePlant(cfg)
    plant.set_controls(steering=0.01, reel_speed=1.0)
    for _ in range(30):
        plant.step(0.1)
    s = plant.sample()
    assert plant.status == "running"
    assert np.linalg.norm(s.position) == pytest.approx(300.0 + 1.0 * plant.time, rel=1e-12)
    assert np.dot(s.velocity, s.position) / np.linalg.norm(s.position) == pytest.approx(1.0, rel=1e-9)


def test_spring_damper_tether_is_one_element_with_the_pod_on_the_kite():
    cfg = PlantConfig(tether=TetherConfig(model="spring_damper"))
    plant = KitePlant(cfg)
    assert plant.node_count == 1
    mu = cfg.tether.mass_per_length
    assert plant.masses[0] == pytest.approx(cfg.kite.mass + cfg.tether.pod_mass + 0.5 * mu * 300.0)


# ---------------------------------------------------------------------------- aerodynamics
def test_the_shipped_lift_spline_is_the_fit_of_the_table_to_rounding():
    """lift_curve() reads the spline's coefficients from data/naca0018_lift_spline.csv (no
    SciPy in the node processes): they are what fitting the table gives. With the SciPy of
    constraints.txt to the bit; another SciPy's banded solve differs in the last bits (1.11:
    by 2.8e-11 at most, against coefficients up to 2.9e3), so the check is to 1e-13 of the
    largest. After a change of the table: kite_sim.aero.write_lift_spline()."""
    from kite_sim.aero import fit_lift_curve

    shipped, fitted = lift_curve(), fit_lift_curve()
    assert np.array_equal(shipped.breaks, fitted.breaks) and shipped.breaks.shape == (105,)
    scale = np.abs(fitted.coefficients).max()
    assert np.abs(shipped.coefficients - fitted.coefficients).max() <= 1e-13 * scale


def test_lift_fit_passes_through_the_table_and_is_odd():
    curve = lift_curve()
    deg, cl = naca0018_table()
    alpha = np.radians(deg)
    np.testing.assert_allclose(curve(alpha), cl, atol=1e-12)
    np.testing.assert_allclose(curve(-alpha), -cl, atol=1e-12)
    a = np.linspace(-math.pi, math.pi, 2001)
    np.testing.assert_allclose(curve(a), -curve(-a), atol=1e-12)
    # periodic: α and α + 2π give the same coefficient
    np.testing.assert_allclose(curve(a[:-1] + 2 * math.pi), curve(a[:-1]), atol=1e-12)
    # linear part of the table: slope 0.11 per degree
    # (the interpolating cubic is not exactly linear there: the stall points bend it by ~0.3%)
    assert curve.slope(math.radians(3.0)) == pytest.approx(0.11 * 180 / math.pi, rel=5e-3)


def aero(position, velocity, wind, pod, steering=0.0, power=0.01, curve_mode=0.0):
    curve = lift_curve()
    p = np.zeros(dyn.N_PARAMS)
    p[dyn.P_RHO] = 1.225
    p[dyn.P_AREA] = 11.0
    p[dyn.P_CD0] = 0.075
    p[dyn.P_K_INDUCED] = 1.0 / (math.pi * 36.0 / 11.0 * 0.7)
    p[dyn.P_POWER] = power
    p[dyn.P_STEERING] = steering
    p[dyn.P_CS_MODE] = curve_mode
    out = np.zeros(3)
    alpha = dyn.kite_aero_force(
        np.asarray(position, float), np.asarray(velocity, float), np.asarray(wind, float),
        np.asarray(pod, float), p, curve.breaks, curve.coefficients, out,
    )
    return alpha, out, p


def test_angle_of_attack_and_force_directions_on_hand_built_states():
    # kite flying +y in still air, pod straight below: e_x = +y, e_y ∥ p × e_x = +x, e_z = −z
    alpha, force, p = aero([0, 0, 100], [0, 20, 0], [0, 0, 0], [0, 0, -1], steering=0.01)
    assert alpha == pytest.approx(0.01, abs=1e-15)
    q = 0.5 * 1.225 * 400 * 11
    cl = lift_curve()(0.01)
    cs = lift_curve()(0.01)
    cd = 0.075 + p[dyn.P_K_INDUCED] * cl**2
    # lift up (−e_z), drag back (−e_x), side force to the kite's left (−e_y = −x)
    np.testing.assert_allclose(force, [-q * cs, -q * cd, q * cl], rtol=1e-12)
    # pod tilted back by β about the flight direction gives α = β + θ_p
    beta = math.radians(8.0)
    alpha, force, _ = aero([0, 0, 100], [0, 20, 0], [0, 0, 0], [0, -math.sin(beta), -math.cos(beta)])
    assert alpha == pytest.approx(beta + 0.01, rel=1e-12)
    # thin-airfoil steering curve C_S = 2πu
    _, force, _ = aero([0, 0, 100], [0, 20, 0], [0, 0, 0], [0, 0, -1], steering=0.01, curve_mode=1.0)
    assert force[0] == pytest.approx(-q * 2 * math.pi * 0.01, rel=1e-12)


def test_aero_frame_is_orthonormal_and_right_handed():
    rng = np.random.default_rng(7)
    for _ in range(50):
        v = rng.normal(size=3) * 20
        pod = rng.normal(size=3)
        pod /= np.linalg.norm(pod)
        ex = v / np.linalg.norm(v)
        ey = np.cross(pod, ex)
        ey /= np.linalg.norm(ey)
        ez = np.cross(ex, ey)
        frame = np.column_stack((ex, ey, ez))
        np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-12)
        alpha, force, p = aero([0, 0, 100], v, [0, 0, 0], pod, steering=0.0, power=0.0)
        assert alpha == pytest.approx(math.acos(np.clip(pod @ ez, -1, 1)), abs=1e-12)
        # zero steering: no side force, the force lies in the (e_x, e_z) plane
        assert abs(force @ ey) < 1e-9 * np.linalg.norm(force)


# ---------------------------------------------------------------------------- flight and events
def test_kite_in_6_m_s_wind_with_zero_steering_stays_aloft_and_bounded():
    plant = KitePlant()
    speeds, heights = [], []
    for _ in range(1200):
        plant.step(0.1)
        s = plant.sample()
        speeds.append(np.linalg.norm(s.velocity))
        heights.append(s.position[2])
    assert plant.status == "running"
    assert min(heights) > 100.0
    assert max(speeds[200:]) < 3.0  # after 20 s the stalled kite drifts slowly
    assert np.all(np.isfinite(plant.positions))
    # symmetric: with zero steering the kite stays in the x–z plane
    assert abs(plant.sample().position[1]) < 1e-6


def test_ground_contact_ends_the_run_as_crashed():
    plant = KitePlant(PlantConfig(tether=TetherConfig(model="spring_damper")))
    for _ in range(300):
        if plant.step(0.1) != "running":
            break
    assert plant.status == "crashed"
    assert 0.0 < plant.status_time < 30.0
    assert plant.step(0.1) == "crashed"  # stays ended, never raises


def test_non_finite_state_ends_the_run_as_diverged():
    """set_state refuses a non-finite state; one that becomes non-finite in flight (here put
    there behind the API's back) ends the run as diverged, with a reason."""
    plant = KitePlant()
    x = plant.positions
    x[3, 0] = np.nan
    with pytest.raises(ValueError, match="must be finite"):
        plant.set_state(x, plant.velocities)
    plant._X[3, 0] = np.nan
    assert plant.step(0.1) == "diverged"
    assert plant.status_reason


def test_the_plant_api_refuses_what_it_cannot_fly_in_one_line():
    """Misuse a researcher runs into: a wrong type, a state of the wrong shape or node
    count, an element out of range, an infinite step; and a failed restart changes nothing."""
    from kite_sim.turbulence import TurbulenceConfig, make_wind
    from kite_sim.wind import WindConfig

    with pytest.raises(TypeError, match="config must be a PlantConfig"):
        KitePlant({"tether": {"elements": 3}})
    with pytest.raises(TypeError, match="wind must be a wind model"):
        KitePlant(PlantConfig(), WindConfig())
    plant = KitePlant()
    n = plant.node_count
    with pytest.raises(ValueError, match="give the 24 rest_lengths too"):
        plant.set_state(plant.positions[1:], plant.velocities[1:])
    with pytest.raises(IndexError, match=f"element = {n} is out of range: must be an integer >= 0 and < {n}"):
        plant.element_tension(n)
    with pytest.raises(IndexError, match="element = -1 is out of range"):
        plant.element_tension(-1)
    with pytest.raises(ValueError, match="must be > 0 and finite"):
        plant.step(math.inf)
    gusty = KitePlant(PlantConfig(), make_wind(WindConfig(), TurbulenceConfig(
        model="simplified_dryden", sigma_longitudinal=1.2, sigma_lateral=1.2, sigma_vertical=1.2)))
    x0, v0 = gusty.positions, gusty.velocities
    for _ in range(30):  # the wind keeps only the gusts of the intervals still to come
        gusty.step(0.1)
    x3 = gusty.positions
    with pytest.raises(ValueError, match="already discarded"):  # the gusts of t = 0 are gone
        gusty.restart(0.0, x0, v0)
    assert gusty.time == pytest.approx(3.0) and np.array_equal(gusty.positions, x3) and gusty.step(0.1) == "running"


def test_the_aerodynamics_readout_is_the_force_the_integrator_flies():
    """With gravity off and no tether drag, a steady constraint-tethered kite's acceleration
    is the aerodynamic force plus the line force over its mass; the coefficients are those
    of the lift curve at α, and C_L / C_D is the model's L/D."""
    plant = KitePlant(PlantConfig.from_dict({"tether": {"model": "constraint"}, "initial": {"speed": 20.0},
                                             "gravity": 0.0}))
    plant.step(5.0)
    aero, s = plant.aerodynamics(), plant.sample()
    mass = plant.masses[-1]
    line = -s.ground_force  # the line pulls the kite towards the anchor as hard as it pulls the anchor
    assert s.acceleration == pytest.approx((aero.force + line) / mass, abs=1e-6 * np.linalg.norm(s.acceleration))
    assert aero.angle_of_attack == pytest.approx(s.angle_of_attack, abs=1e-12)
    assert aero.airspeed == pytest.approx(np.linalg.norm(s.apparent_wind), rel=1e-12)
    assert aero.lift_to_drag == pytest.approx(aero.lift_coefficient / aero.drag_coefficient)
    q = 0.5 * plant.config.air_density * aero.airspeed**2 * plant.config.kite.area
    coefficients = np.hypot(np.hypot(aero.lift_coefficient, aero.drag_coefficient), aero.side_coefficient)
    assert np.linalg.norm(aero.force) == pytest.approx(q * coefficients, rel=1e-12)


def test_the_constraint_tether_reports_its_force_as_the_element_tension():
    """The constraint tether is a rigid link: its one element's tension is the line force
    along it (the anchor force's radial part), its rest length the paid-out length."""
    plant = KitePlant(PlantConfig.from_dict({"tether": {"model": "constraint"}, "initial": {"speed": 20.0}}))
    plant.step(1.0)
    r = plant.positions[0]
    radial = float(np.dot(plant.sample().ground_force, r) / np.linalg.norm(r))
    assert radial > 1000.0 and plant.element_tension(0) == pytest.approx(radial, rel=1e-12)
    plant.set_controls(reel_speed=2.0)
    plant.step(1.0)
    assert plant.rest_lengths == pytest.approx([plant.tether_length], rel=1e-12)
    assert plant.tether_length == pytest.approx(302.0, abs=1e-6)
    still = KitePlant(PlantConfig.from_dict({"tether": {"model": "constraint"}}))  # from rest, in 6 m/s
    still.step(1.0)
    assert still.element_tension(0) < 0.0  # it pushes while the falling kite builds up airspeed (plant.md)


def test_non_finite_control_is_refused():
    plant = KitePlant()
    with pytest.raises(ValueError, match="steering"):
        plant.set_controls(steering=float("nan"))


# ---------------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    "data, field",
    [
        ({"kite": {"mass": -1.0}}, "plant.kite.mass"),
        ({"tether": {"elements": 0}}, "plant.tether.elements"),
        ({"tether": {"length": 5.0}}, "plant.tether.length"),
        ({"tether": {"radius": 0.0}}, "plant.tether.radius"),
        ({"kite": {"steering_curve": "banking"}}, "plant.kite.steering_curve"),
        ({"wings": 2}, "unknown key 'wings'"),
        ({"tether": {"colour": "red"}}, "unknown key 'colour'"),
        ({"integrator": {"rtol": 0.0}}, "plant.integrator.rtol"),
        ({"tether": {"drag": 0.5}}, "plant.tether.drag = 0.5 has the wrong type: expected true or false"),
        ({"kite": {"aerodynamics": 1}}, "plant.kite.aerodynamics = 1 has the wrong type"),  # not a switch: say true
        ({"ground_contact": -3.0}, "plant.ground_contact = -3.0 has the wrong type"),
    ],
)
def test_invalid_config_is_refused_naming_the_field(data, field):
    with pytest.raises(ConfigError, match="^" + field.replace(".", r"\.") if field.startswith("plant.") else field) as info:
        PlantConfig.from_dict(data)
    assert "\n" not in str(info.value)


def test_config_loads_from_yaml(tmp_path):
    path = tmp_path / "plant.yaml"
    path.write_text("kite:\n  mass: 15.0\ntether:\n  elements: 10\n")
    cfg = PlantConfig.from_yaml(path)
    assert cfg.kite.mass == 15.0 and cfg.tether.elements == 10 and cfg.tether.length == 300.0


def test_construction_compiles_every_kernel_a_step_needs():
    """The first step of a run must not stop to compile (or load from numba's cache): a fresh
    interpreter, so specializations compiled by other tests do not hide a missing one."""
    import subprocess
    import sys

    code = """
from kite_sim import dynamics as dyn
from kite_sim.config import InitialStateConfig, PlantConfig
from kite_sim.plant import KitePlant
from kite_sim import turbulence as tb, wind
from kite_sim.turbulence import TurbulenceConfig, make_wind
kernels = (dyn.advance, dyn.ground_rest_length, dyn.ground_strain_rate_offset, wind.wind_velocity, tb._propagate)
turbulence = TurbulenceConfig(model="simplified_dryden", sigma_longitudinal=1.0, sigma_lateral=1.0, sigma_vertical=1.0)
plant = KitePlant(PlantConfig(initial=InitialStateConfig(speed=20.0)), make_wind(turbulence=turbulence))
before = [list(k.signatures) for k in kernels]
plant.set_controls(steering=0.01, reel_speed=3.0)
for _ in range(60):
    plant.step(0.1)
plant.element_tension(0)
assert plant.status == "running" and plant.stats.splits > 0
print(before == [list(k.signatures) for k in kernels], all(before))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["True", "True"]


@pytest.mark.parametrize("name, value", [("steering", 1e300), ("power_setting", 0.6), ("reel_speed", -20.5),
                                         ("reel_speed", math.nan)])
def test_out_of_range_controls_are_refused_and_change_nothing(name, value):
    # a finite but huge power setting or reel speed once stalled or diverged the integrator
    plant = KitePlant()
    plant.set_controls(steering=0.01, power_setting=0.02, reel_speed=1.0)
    with pytest.raises(ValueError, match=name):
        plant.set_controls(**{"steering": 0.005, name: value})  # the valid part is not applied either
    assert (plant.steering, plant.power_setting, plant.reel_speed) == (0.01, 0.02, 1.0)


def test_plant_node_takes_only_commands_the_plant_takes():
    # the plant node screens commands with the plant's own check
    from kite_sim.nodes import plant_node
    from kite_sim.plant import CONTROL_LIMITS, control_error

    assert plant_node.control_error is control_error
    for name, (limit, _) in CONTROL_LIMITS.items():
        assert control_error(name, limit) is None and control_error(name, -limit) is None
        assert control_error(name, 0.0) is None
        assert all(control_error(name, v) for v in (limit * 1.0001, -1e300, math.inf, math.nan))


@pytest.mark.ros  # a participant of its own: kept off the graphs the other ROS tests start
def test_plant_node_takes_operator_inputs_at_the_next_instant(monkeypatch):
    """A reel speed or power setting from the operator is applied at the start of the next
    instant, not mid-instant (where it would change what is flown after the instant's truth
    was recorded, and what ClosedLoop would never fly)."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter

    from kite_msgs_py.conversions import cdr_float64
    from kite_sim.nodes import NODE_OPTIONS
    from kite_sim.nodes.plant_node import NODE_NAME, PlantNode

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=next_domain())
    try:
        node = rclpy.create_node(NODE_NAME, context=context, **NODE_OPTIONS,
                                 parameter_overrides=[Parameter("ros.expect_answers", value=False)])
        pn = PlantNode(stop=None, node=node)
        assert pn._build_plant() and pn.plant.reel_speed == 0.0
        pn._operator_value("reel_speed", cdr_float64(1.5))
        pn._operator_value("power_setting", cdr_float64(0.05))
        assert pn.plant.reel_speed == 0.0 and pn.plant.power_setting == pytest.approx(0.01)
        pn._begin_instant()
        assert pn.exit_code == 0 and pn.phase == "ack"  # the instant began cleanly, waiting for the sensors
        assert pn.plant.reel_speed == 1.5 and pn.plant.power_setting == 0.05
        pn._operator_value("reel_speed", cdr_float64(2.5))  # mid-instant: held for the next one
        assert pn.plant.reel_speed == 1.5
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("elements, speed", [(200, -10.0), (100, -20.0)])
def test_fast_reel_in_on_a_fine_chain_shortens_the_line_by_what_was_reeled(elements, speed):
    """A review: with one split or merge per 0.1-s check, a fast reel-in on a finely divided
    chain took the ground element to the floor of its rest length part-way through a check,
    and the line stopped shortening while the winch counted on (37 of 50 m at 200 elements,
    10 m/s). The check is cut short before that."""
    plant = KitePlant(PlantConfig(tether=TetherConfig(elements=elements), initial=InitialStateConfig(speed=20.0)))
    plant.set_controls(reel_speed=speed)
    start, t0 = plant.tether_length, plant.time
    for _ in range(20):
        plant.step(0.1)
    assert plant.status == "running"
    assert plant.tether_length == pytest.approx(start + speed * (plant.time - t0), abs=1e-4)  # (merges: µm)


def test_a_spring_damper_tether_reeled_out_stays_one_element_with_the_pod_on_the_kite():
    """A review: past 1.5 × its length the spring-damper tether was split like a chain, and the
    pod's 7 kg moved from the kite to the new node near the ground."""
    cfg = PlantConfig(tether=TetherConfig(model="spring_damper", length=100.0), initial=InitialStateConfig(speed=20.0))
    plant = KitePlant(cfg)
    kite_mass = plant.masses[-1]
    plant.set_controls(reel_speed=10.0)
    for _ in range(60):
        plant.step(0.1)
    assert plant.status == "running" and plant.node_count == 1
    assert plant.tether_length == pytest.approx(160.0, rel=1e-9)
    # the tether's own mass grows with its length; the kite and the pod stay where they were
    assert plant.masses[-1] == pytest.approx(kite_mass + 0.5 * cfg.tether.mass_per_length * 60.0, rel=1e-9)
