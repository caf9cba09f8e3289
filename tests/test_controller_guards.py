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
