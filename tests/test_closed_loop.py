"""Short closed-loop tests: the controllers on the thesis plant (point-mass kite, 25-element chain
tether, 6 m/s wind), in-process, asserting tracking — not just completion.

Bounds are set from the measured figures in docs/results.md with a margin (the runs are
deterministic, so the margin covers platform floating-point differences, not noise):
calm 60 s J = 0.0025, σ = 1.2 seed 4 J = 0.0018 (adaptive) vs 0.054 (PI).
"""

from __future__ import annotations

import numpy as np
import pytest

from kite_controller.adaptive import THESIS_VALUES
from kite_sim.runner import ClosedLoop, SimulationConfig

TURBULENCE = {"model": "simplified_dryden", "sigma_longitudinal": 1.2, "sigma_lateral": 1.2,
              "sigma_vertical": 1.2, "correlation_rate": 1.0}
LIMIT, RATE = 0.015, 0.05


def fly(controller="adaptive", ctrl=None, seed=0, turbulence=False, duration=60.0):
    d = {"simulation": {"duration": duration, "controller": controller, "seed": seed}, "controller": ctrl or {}}
    if turbulence:
        d["turbulence"] = TURBULENCE
    cl = ClosedLoop(SimulationConfig.from_dict(d))
    cl.run()
    return cl, cl.summary()


@pytest.fixture(scope="module")
def calm():
    return fly()


def test_calm_adaptive_tracks_the_figure_eight(calm):
    cl, s = calm
    assert s["status"] == "completed" and s["held_commands"] == 0
    assert s["settle_s"] is not None and s["settle_s"] < 25.0  # first full figure eight
    assert s["cycles"] > 1.5
    assert s["mean_tracking_error"] < 0.004  # measured 0.0025 (1.5 m at 300 m)
    assert s["max_tracking_error"] < 0.02  # measured 0.014, at the lobe bottoms (steering authority)


def test_calm_steering_within_limits(calm):
    cl, _ = calm
    u = np.array(cl.record.steering)
    t = np.array(cl.record.stamp_ns) * 1e-9
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) <= LIMIT + 1e-15
    assert np.max(np.abs(np.diff(u) / np.diff(t))) <= RATE * (1 + 1e-9)


def test_deviations_improve_on_the_thesis_as_printed(calm):
    _, s = calm
    _, thesis = fly(ctrl=THESIS_VALUES)
    assert thesis["status"] == "completed"
    assert thesis["mean_tracking_error"] > 3.0 * s["mean_tracking_error"]  # measured 0.0108 vs 0.0025


def test_turbulent_adaptive_beats_pi_on_the_same_seed():
    _, ad = fly(seed=4, turbulence=True)
    _, pi = fly(controller="pi", seed=4, turbulence=True)
    assert ad["status"] == pi["status"] == "completed"
    assert ad["mean_tracking_error"] < 0.005  # measured 0.0018
    assert pi["mean_tracking_error"] > 5.0 * ad["mean_tracking_error"]  # measured 0.054
    assert pi["steering_max_abs"] <= LIMIT + 1e-15
