"""Figure-eight reference of §5.2 (5.1): θ0, closure, interpolation, search."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import j0, jn_zeros

from kite_controller import geometry as geo
from kite_controller.reference import BESSEL_ZERO, REFERENCE_LENGTH, FigureEight, closing_theta0


@pytest.fixture(scope="module")
def ref():
    return FigureEight()


#: the first zero of J0 to 24 digits (Abramowitz & Stegun, table 9.5; Newton on the series in
#: 50-digit decimals gives the same)
J0_FIRST_ZERO = "2.404825557695772768621632"


def test_constants():
    # within one ulp of the true zero, and of SciPy's, whose last bit differs between releases
    # (1.11: the nearest double; 1.12 and later: the one below, which this constant is)
    from decimal import Decimal

    assert abs(Decimal(BESSEL_ZERO) - Decimal(J0_FIRST_ZERO)) < Decimal(math.ulp(BESSEL_ZERO))
    assert abs(BESSEL_ZERO - float(jn_zeros(0, 1)[0])) <= math.ulp(BESSEL_ZERO)
    assert BESSEL_ZERO == pytest.approx(2.404825557695773, abs=1e-14)
    assert abs(j0(BESSEL_ZERO)) < 1e-15
    assert REFERENCE_LENGTH == pytest.approx(4.0 / 3.0)


def test_theta0_is_the_thesis_value_and_A_minus_half_pi(ref):
    assert round(ref.theta0, 6) == 0.834029  # thesis §5.2
    assert ref.theta0 == pytest.approx(BESSEL_ZERO - math.pi / 2, abs=1e-10)


@pytest.mark.parametrize("elevation_deg", [0.0, 10.0, 45.0])
def test_theta0_does_not_depend_on_the_start_elevation(elevation_deg):
    assert closing_theta0(math.radians(elevation_deg)) == pytest.approx(BESSEL_ZERO - math.pi / 2, abs=1e-10)


def test_closure_to_1e8(ref):
    assert ref.closure_error < 1e-8
    # independent integration from the start point, at the root found
    def rhs(s, y):
        th = BESSEL_ZERO * (math.cos(2 * math.pi * s / REFERENCE_LENGTH) - 1) + ref.theta0
        return [math.cos(th) / math.cos(y[1]), math.sin(th)]

    sol = solve_ivp(rhs, (0, REFERENCE_LENGTH), [0.0, math.radians(30)], method="Radau", rtol=1e-12, atol=1e-14)
    end = geo.patch(sol.y[0, -1], sol.y[1, -1])
    assert np.linalg.norm(end - geo.patch(0.0, math.radians(30))) < 1e-8
    # a different θ0 does not close
    bad = FigureEight(theta0=ref.theta0 + 0.05)
    assert bad.closure_error > 1e-4


def test_start_point_and_shape(ref):
    assert np.allclose(ref.gamma(0.0), geo.patch(0.0, math.radians(30)), atol=1e-15)
    w = np.array([ref.coordinates(s)[1] for s in np.linspace(0, ref.length, 2000)])
    assert math.degrees(w.min()) == pytest.approx(24.706, abs=1e-3)
    assert math.degrees(w.max()) == pytest.approx(35.294, abs=1e-3)
    shifted = FigureEight(azimuth=0.3)
    assert np.allclose(geo.azimuth_elevation(shifted.gamma(0.5))[0], geo.azimuth_elevation(ref.gamma(0.5))[0] + 0.3)


def test_periodic_and_interpolation_accuracy(ref):
    rhs = lambda s, y: [math.cos(ref.theta(s)) / math.cos(y[1]), math.sin(ref.theta(s))]  # noqa: E731
    dense = solve_ivp(rhs, (0, ref.length), [0.0, ref.elevation], method="DOP853", rtol=1e-13, atol=1e-14,
                      dense_output=True)
    rng = np.random.default_rng(1)
    for s in rng.uniform(0, ref.length, 50):
        v, w = dense.sol(s)
        assert np.linalg.norm(ref.gamma(s) - geo.patch(v, w)) < 1e-10
        g0, t0, th0, d0 = ref.evaluate(s)
        g1, t1, th1, d1 = ref.evaluate(s + 3 * ref.length)
        assert np.allclose(g0, g1, atol=1e-12) and th0 == pytest.approx(th1) and d0 == pytest.approx(d1, abs=1e-9)


def test_tangent_and_turning_angle_are_consistent(ref):
    for s in np.linspace(0, ref.length, 13):
        g, t, th, dth = ref.evaluate(s)
        g, t = np.array(g), np.array(t)
        assert np.linalg.norm(t) == pytest.approx(1.0) and abs(g @ t) < 1e-14
        h = 1e-6
        assert np.allclose((ref.gamma(s + h) - ref.gamma(s - h)) / (2 * h), t, atol=1e-8)
        xd, yd = geo.tangent_components(g, t)
        assert math.atan2(yd, xd) == pytest.approx(float(geo.wrap_angle(th)), abs=1e-12)
        assert dth == pytest.approx((ref.theta(s + h) - ref.theta(s - h)) / (2 * h), abs=1e-6)
    # θ_t(s) of (5.1)
    assert ref.theta(0.0) == pytest.approx(ref.theta0)
    assert ref.theta(ref.length / 2) == pytest.approx(ref.theta0 - 2 * BESSEL_ZERO)


def test_closest_point_search(ref):
    for s in (0.1, 0.5, 0.9, 1.3):
        assert ref.closest(ref.gamma(s)) == pytest.approx(s, abs=1e-9)
        g, t, _, _ = ref.evaluate(s)
        n = np.cross(g, t)
        p = np.array(g) + 0.01 * n
        p /= np.linalg.norm(p)
        assert ref.closest(p) == pytest.approx(s, abs=5e-4)
    assert_heading_picks_the_branch_at_the_crossing(ref)


def assert_heading_picks_the_branch_at_the_crossing(ref):
    """The self-crossing: two branches equally close, the heading picks the one flown."""
    gam = ref.sample(4000)
    d = np.linalg.norm(gam[:, None, :] - gam[None, :, :], axis=-1)
    idx = np.arange(4000)
    d[np.abs(idx[:, None] - idx[None, :]) < 400] = 9.0
    i, j = np.unravel_index(np.argmin(d), d.shape)
    si, sj = i * ref.length / 4000, j * ref.length / 4000
    cross = 0.5 * (gam[i] + gam[j])
    cross /= np.linalg.norm(cross)
    for s in (si, sj):
        found = ref.closest(cross, ref.tangent(s), heading_weight=0.05)
        assert abs((found - s + ref.length / 2) % ref.length - ref.length / 2) < 0.01


def test_lowest_allowed_start_keeps_the_whole_figure_eight_above_the_horizon():
    """The curve spans ±0.0923 rad in elevation around its start: the config's lower bound
    0.1 rad keeps all of it in the sky, and a lower start is refused with the range."""
    from kite_controller.adaptive import AdaptiveControllerConfig
    from kite_msgs_py.config import ConfigError

    ref = FigureEight(elevation=0.1)
    lowest = float(np.min(np.arcsin(ref._gamma_table[:, 2])))
    assert 0.0 < lowest < 0.01
    assert 0.1 - lowest == pytest.approx(0.0923, abs=5e-4)
    with pytest.raises(ConfigError, match=r"reference_elevation = 0.09 is out of range: must be >= 0.1"):
        AdaptiveControllerConfig(reference_elevation=0.09)


def test_reversed_is_the_same_curve_traced_backwards(ref):
    """θ0 + π is the other closing root: γ_rev(s) = γ_t(L − s), T_rev(s) = −T_t(L − s), and the
    geodesic curvature changes sign (the same turns, flown the other way)."""
    rev = FigureEight(reverse=True)
    assert rev.theta0 == pytest.approx(BESSEL_ZERO + math.pi / 2, abs=1e-10)
    assert rev.closure_error < 1e-8
    for s in np.linspace(0.0, REFERENCE_LENGTH, 37):
        assert np.linalg.norm(rev.gamma(s) - ref.gamma(REFERENCE_LENGTH - s)) < 1e-9
        assert np.linalg.norm(rev.tangent(s) + ref.tangent(REFERENCE_LENGTH - s)) < 1e-9
        assert rev.geodesic_curvature(s) == pytest.approx(-ref.geodesic_curvature(REFERENCE_LENGTH - s), abs=1e-7)
    # the thesis' curve climbs through its start (0.86° from the crossing), the reversed one dives
    assert ref.tangent(0.0)[2] > 0.5 and rev.tangent(0.0)[2] < -0.5
    # acquisition and the progress-window projection follow the reversed direction
    assert_heading_picks_the_branch_at_the_crossing(rev)
    index = rev.table_index(rev.gamma(0.2))
    for s in np.linspace(0.2, 0.2 + REFERENCE_LENGTH, 200):  # a lap forwards along the reversed curve
        index, dist = rev.cross_track(index, rev.gamma(s))
        lag = (index * rev.step - s + REFERENCE_LENGTH / 2) % REFERENCE_LENGTH - REFERENCE_LENGTH / 2
        assert dist < 1e-3 and abs(lag) <= rev.step


def test_reference_direction_is_a_validated_controller_setting():
    from kite_controller.adaptive import AdaptiveController, AdaptiveControllerConfig
    from kite_msgs_py.config import ConfigError

    assert AdaptiveControllerConfig().reference_direction == "thesis"
    law = AdaptiveController(AdaptiveControllerConfig(reference_direction="reversed"))
    assert law.reference.reverse and law.reference.theta0 == pytest.approx(BESSEL_ZERO + math.pi / 2, abs=1e-10)
    with pytest.raises(ConfigError, match=r"reference_direction = 'backwards' is not allowed: must be one of 'thesis', 'reversed'"):
        AdaptiveControllerConfig(reference_direction="backwards")


def test_cross_track_errors_measure_the_distance_to_the_curve(ref):
    """kite_sim.analysis.cross_track_errors: a path on the curve is 0 away; one offset sideways
    by d (along γ_t × T_t) is d away to first order, whatever s_c a controller paired it with."""
    from kite_sim.analysis import cross_track_errors

    s = np.linspace(0.3, 0.3 + 1.2 * REFERENCE_LENGTH, 600)  # past a full lap, from one lobe
    on = np.array([ref.gamma(x) for x in s])
    assert np.max(cross_track_errors(on, ref)) < 1e-6  # between table points too (the chord's sag)
    d = 0.004
    off = []
    for x in s:
        g, t, _, _ = ref.evaluate(x)
        p = np.array(g) + d * np.cross(g, t)
        off.append(p / np.linalg.norm(p))
    err = cross_track_errors(np.array(off), ref)
    assert np.all(np.abs(err - d) < 1e-6)  # the sideways offset, to second order in d
    gap = np.array(off)
    gap[10] = np.nan
    assert np.isnan(cross_track_errors(gap, ref)[10]) and np.all(np.isfinite(np.delete(cross_track_errors(gap, ref), 10)))
