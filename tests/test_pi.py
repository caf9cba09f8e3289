"""The linear comparison law (5.3): u = −e with P = 0.03, I = 0.09, the same limits."""

import math

import numpy as np
import pytest

from kite_controller import PIController, PIControllerConfig, make_controller
from kite_controller import geometry as geo
from test_adaptive import fly_toy, sphere_measurement

LIM = 0.015


def test_defaults():
    c = PIControllerConfig()
    assert (c.P, c.I) == (0.03, 0.09)
    assert (c.steering_limit, c.steering_rate_limit, c.rate) == (0.015, 0.05, 10.0)


#: these tests put the kite off the curve on purpose: acquire it there, do not move the curve to it
HERE = {"acquire_heading_weight": 0.0, "acquire_move_distance": 10.0}


def first_output(v, w, theta, **cfg):
    c = make_controller("pi", dict(cfg, **HERE))
    return c, c.update(sphere_measurement(0, v, w, theta, 0.1))


def test_sign_is_stabilising():
    c, _ = first_output(0.0, 0.5, 0.0)
    ref = c.reference
    s = 0.4
    g, t, th, _ = ref.evaluate(s)
    v, w = geo.azimuth_elevation(np.array(g))
    # on the reference, heading turned counter-clockwise (θ > θ_t): steer clockwise (u < 0)
    c = PIController(PIControllerConfig(**HERE))
    out = c.update(sphere_measurement(0, v, w, th + 0.05, 0.1))
    assert out.turning_angle > out.reference_turning_angle
    assert out.steering < 0
    assert out.steering == pytest.approx(max(-0.005, -(0.03 * 0.05 + 0.09 * out.signed_tracking_error)))
    # left of the reference with the right heading: μ > 0, steer clockwise
    n = np.cross(g, t)
    p = np.array(g) + 0.01 * n
    p /= np.linalg.norm(p)
    v, w = geo.azimuth_elevation(p)
    c = PIController(PIControllerConfig(**HERE))
    e1, e2 = geo.tangent_basis(v, w)
    theta = math.atan2(float(np.dot(t, e2)), float(np.dot(t, e1)))
    out = c.update(sphere_measurement(0, v, w, theta, 0.1))
    assert out.signed_tracking_error > 0
    assert out.steering < 0


def test_limits_hold():
    c = make_controller("pi", {})
    t, err, u, outs = fly_toy(c, duration=30.0, mass=10.0)
    assert np.max(np.abs(u)) <= LIM
    assert np.max(np.abs(np.diff(u))) <= 0.005 + 1e-15
    assert all(o.ok for o in outs)


def test_tracks_but_worse_than_the_adaptive_law():
    t, err_pi, _, _ = fly_toy(make_controller("pi", {}), duration=60.0, mass=10.0)
    _, err_ad, _, _ = fly_toy(make_controller("adaptive", {"kite_mass": 10.0}), duration=60.0, mass=10.0)
    late = t >= 20.0
    # a proportional law needs an error to produce the turning command: bounded, not small
    assert err_pi[late].mean() < 0.05
    assert err_pi[t >= 40.0].mean() < 1.5 * err_pi[(t >= 20.0) & (t < 40.0)].mean()
    assert err_pi[late].mean() > 3 * err_ad[late].mean()
