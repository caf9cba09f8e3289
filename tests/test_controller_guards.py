"""Guards of the controller library against finite but absurd data and config (pure, no ROS).

The kite flies a circle of latitude (tests/scripted_kite.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_controller import AdaptiveControllerConfig, make_controller
from kite_msgs_py.config import ConfigError
from kite_msgs_py.measurement import MeasurementSet
from scripted_kite import circle_set

def test_one_absurd_acceleration_does_not_poison_the_estimator():
    # found by review: a single finite glitch (r̈ off by 1e9 m/s²) overflowed the estimator
    # step past its guard; the weights went NaN for good and every later sample was held
    ctrl = make_controller("adaptive", {})
    for k in range(417):
        ctrl.update(circle_set(k))
    m = circle_set(417)
    ctrl.update(MeasurementSet(m.stamp_ns, m.position, m.velocity, m.acceleration + np.array([0.0, 0.0, -1e9]),
                               m.apparent_wind, m.attitude))
    outs = [ctrl.update(circle_set(k)) for k in range(418, 430)]
    assert np.isfinite(ctrl.estimator.weights).all() and math.isfinite(ctrl.estimator.zeta)
    assert ctrl.estimator.rejected_intervals >= 1
    assert outs[-1].status == "ok" and all(math.isfinite(o.steering) for o in outs)


@pytest.mark.parametrize("law", ["adaptive", "pi"])
def test_the_first_command_after_a_held_stale_command_respects_the_rate_limit(law):
    ctrl = make_controller(law, {})
    for k in range(100):
        out = ctrl.update(circle_set(k))
    t = out.stamp_ns
    ctrl.stale(t + 600_000_000)
    held = ctrl.stale(t + 700_000_000)
    assert held.status == "stale"
    nxt = ctrl.update(circle_set(0, stamp=t + 800_000_000, speed=-20.0, phi0=0.3))  # 0.1 s later
    limit = ctrl.config.steering_rate_limit * 0.1
    assert abs(nxt.steering - held.steering) <= limit * (1 + 1e-12)


def test_path_length_gain_must_keep_the_correction_step_stable():
    AdaptiveControllerConfig(path_length_gain=1.0, measurement_timeout=2.0)  # k_s·dt = 2: still stable
    with pytest.raises(ConfigError, match="path_length_gain .* 2/measurement_timeout"):
        AdaptiveControllerConfig(path_length_gain=5.0, measurement_timeout=0.5)


def test_an_integer_too_large_for_a_float_is_a_config_error():
    with pytest.raises(ConfigError, match="K = .* too large"):
        AdaptiveControllerConfig(K=10**400)


def _numeric_fields(cls):
    import dataclasses

    return [f for f in dataclasses.fields(cls) if f.type in ("float", "int", float, int)]


@pytest.mark.parametrize("law", ["adaptive", "pi"])
def test_every_numeric_setting_is_bounded_and_either_end_of_its_range_flies_finite_commands(law):
    """A setting the config accepts must not be able to turn the law into NaN or a command
    beyond its limits: each number has a finite range (found by review: P = 5e-324 was
    accepted and disabled the law, status non_finite_law), and at either end of it, every
    other setting at its default, the law's commands on the scripted circle stay finite and
    within the limits (a config error from a cross-field check is a fine answer too)."""
    from kite_controller import PIControllerConfig

    cls = AdaptiveControllerConfig if law == "adaptive" else PIControllerConfig
    assert len(_numeric_fields(cls)) >= 12
    for f in _numeric_fields(cls):
        lo = f.metadata["ge"] if f.metadata["ge"] is not None else f.metadata["gt"]
        hi = f.metadata["le"] if f.metadata["le"] is not None else f.metadata["lt"]
        assert lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi), f.name
        ends = [lo if f.metadata["ge"] is not None else lo + abs(lo) * 1e-9 + 1e-12,
                hi if f.metadata["le"] is not None else hi - abs(hi) * 1e-9 - 1e-12]
        for value in ends:
            value = type(f.default)(value) if isinstance(f.default, int) else float(value)
            try:
                ctrl = make_controller(law, {f.name: value})
            except ConfigError:
                continue
            limit, rate = ctrl.config.steering_limit, ctrl.config.steering_rate_limit
            prev = 0.0
            for k in range(120):
                out = ctrl.update(circle_set(k))
                assert math.isfinite(out.steering) and abs(out.steering) <= limit, (f.name, value, out)
                assert out.status != "non_finite_law", (f.name, value)  # holds may be configured, NaN not
                assert abs(out.steering - prev) <= rate * 0.1 * (1 + 1e-9) + 1e-15, (f.name, value)
                prev = out.steering


def test_a_huge_but_finite_position_is_not_mistaken_for_the_zenith():
    """r = 1e200 × a sample's direction: γ is that direction (not the pole, as when |r|²
    overflowed to inf); 1e200 m away the same speed is no angular speed, so the law holds
    with path_speed_zero, and the next ordinary sample is answered normally."""
    ctrl = make_controller("adaptive", {})
    for k in range(50):
        ctrl.update(circle_set(k))
    m = circle_set(50)
    far = MeasurementSet(m.stamp_ns, m.position / np.linalg.norm(m.position) * 1e200, m.velocity, m.acceleration,
                         m.apparent_wind, m.attitude)
    out = ctrl.update(far)
    assert out.status == "path_speed_zero" and math.isfinite(out.steering)
    assert ctrl.update(circle_set(51)).status == "ok"


def _with_velocity(m: MeasurementSet, velocity) -> MeasurementSet:
    return MeasurementSet(m.stamp_ns, m.position, np.asarray(velocity, dtype=float), m.acceleration,
                          m.apparent_wind, m.attitude)


@pytest.mark.parametrize("law", ["adaptive", "pi"])
def test_one_absurd_velocity_is_held_and_leaves_the_path_length_as_it_was(law):
    """A finite velocity of 1e18 m/s (a driver's glitch) passed every check: one Heun step
    carried s_c ~1e15 ahead, where a double cannot resolve a point on the figure eight, and the
    kite never tracked again (a review: |μ| 0.0022 → 0.37). No kite flies faster than
    max_path_speed (10 rad/s) about the ground station, so the law holds, s_c untouched."""
    ctrl = make_controller(law, {})
    for k in range(200):
        before = ctrl.update(circle_set(k))
    out = ctrl.update(_with_velocity(circle_set(200), circle_set(200).velocity * 1e18))
    assert out.status == "path_speed_implausible" and out.steering == before.steering
    after = ctrl.update(circle_set(201))
    steady = make_controller(law, {})
    for k in range(202):
        if k != 200:
            want = steady.update(circle_set(k))
    # the held sample changes nothing but the interval the next one is answered over
    assert after.status == "ok"
    assert after.corrected_path_length == pytest.approx(want.corrected_path_length, abs=1e-3)
    assert abs(after.corrected_path_length - before.corrected_path_length) < 0.01


@pytest.mark.parametrize("first", [True, False])
def test_a_velocity_whose_square_overflows_is_held_not_raised(first):
    """[1.5e308, −1.5e308, 1e308] sums to a finite 1e308, so the input check passed, and |v|²
    overflowed inside the kinematics: update raised, and a law freshly acquiring went on
    raising until the data were stale (a review). Now it is held with non_finite_input, the
    state untouched, and the next ordinary sample is answered."""
    ctrl = make_controller("adaptive", {})
    start = 0 if first else 100
    for k in range(start):
        ctrl.update(circle_set(k))
    out = ctrl.update(_with_velocity(circle_set(start), [1.5e308, -1.5e308, 1e308]))
    assert out.status == "non_finite_input" and math.isfinite(out.steering)
    assert ctrl.update(circle_set(start + 1)).status == "ok"


def test_max_path_speed_must_exceed_min_path_speed():
    with pytest.raises(ConfigError, match=r"max_path_speed = 0.001 is out of range: must be > .*min_path_speed"):
        AdaptiveControllerConfig(max_path_speed=1e-3)
