"""Short closed-loop tests: the controllers on the thesis plant (point-mass kite, 25-element chain
tether, 6 m/s wind), in-process, asserting tracking — not just completion.

Bounds are set from the measured figures in docs/results.md with a margin (the runs are
deterministic, so the margin covers platform floating-point differences, not noise):
calm 60 s J = 0.0018, σ = 1.2 seed 4 J = 0.0016 (adaptive) vs 0.054 (PI), 60 s each.
"""

from __future__ import annotations

import numpy as np
import pytest

from kite_controller.adaptive import PRINTED_LAW_VALUES, THESIS_VALUES
from kite_controller.reference import FigureEight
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
    assert s["mean_tracking_error"] < 0.004  # measured 0.0018 (0.5 m at 300 m)
    assert s["max_tracking_error"] < 0.02  # measured 0.0099, at the lobe bottoms (steering authority)


def test_calm_steering_within_limits(calm):
    cl, _ = calm
    u = np.array(cl.record.steering)
    t = np.array(cl.record.stamp_ns) * 1e-9
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) <= LIMIT + 1e-15
    assert np.max(np.abs(np.diff(u) / np.diff(t))) <= RATE * (1 + 1e-9)


def test_deviations_improve_on_the_thesis_values_and_on_the_law_as_printed(calm):
    """The tuned profile beats the thesis' values (deviations 10-12, 14, 15), and these beat the
    law as printed (deviation 5, the s_c feedback, above all), also in the distance to the
    curve itself, which no re-indexing of s_c can lower."""
    _, s = calm
    _, thesis = fly(ctrl=THESIS_VALUES)
    _, printed = fly(ctrl=PRINTED_LAW_VALUES)
    assert thesis["status"] == printed["status"] == "completed"
    assert thesis["mean_tracking_error"] > 3.0 * s["mean_tracking_error"]  # measured 0.0108 vs 0.0019
    assert printed["mean_tracking_error"] > 3.0 * thesis["mean_tracking_error"]  # measured 0.0418
    assert printed["mean_cross_track_error"] > 2.0 * thesis["mean_cross_track_error"]  # measured 0.031 vs 0.010


def test_turbulent_adaptive_beats_pi_on_the_same_seed():
    _, ad = fly(seed=4, turbulence=True)
    _, pi = fly(controller="pi", seed=4, turbulence=True)
    assert ad["status"] == pi["status"] == "completed"
    assert ad["mean_tracking_error"] < 0.005  # measured 0.0016
    assert pi["mean_tracking_error"] > 5.0 * ad["mean_tracking_error"]  # measured 0.054
    assert pi["steering_max_abs"] <= LIMIT + 1e-15


def test_sign_projection_keeps_the_law_alive_through_a_stall_in_slow_turbulence():
    """σ = 1.2, δ = 0.25, seed 16: at ~17 s the kite nearly stops at a lobe top in a downdraft.
    Unguarded, the estimator drives B̂ through zero to ~−1e20 and the law freezes u while the
    kite dives into the ground; with the sign projection (the default) the C_y weights stay
    above 0.2 × their initial value, B̂ stays of the order of the model's (~70 rad/s per rad;
    it changes sign only through λ while the kite's ground speed is nearly zero) and the run
    completes its figure eight (docs/controller.md, deviation 14)."""
    slow = dict(TURBULENCE, correlation_rate=0.25)

    def run(ctrl):
        d = {"simulation": {"duration": 150.0, "seed": 16, "cycles": 1.0}, "turbulence": slow, "controller": ctrl}
        cl = ClosedLoop(SimulationConfig.from_dict(d))
        cl.run()
        b = np.array([t.get("control_effectiveness", np.nan) for t in cl.record.tracking])
        return cl.summary()["status"], b, np.array(cl.record.weights)[:, 1]

    no_preview = {"preview_horizon": 0.0}  # the guard alone, as traced (deviation 14)
    status, b, wy = run(no_preview)
    assert status == "completed"
    assert np.min(wy) >= 0.2 * wy[0, 0] - 1e-12 and np.nanmax(np.abs(b)) < 1e3
    status, b, _ = run(dict(no_preview, sign_projection=False))
    assert status == "crashed" and np.nanmin(b) < -1e6
    assert run({})[0] == "completed"  # the simulation profile, preview on


def test_preview_cuts_the_calm_air_error_at_the_infeasible_lobe_bottoms(calm):
    """Turning early by the predicted shortfall (deviation 15) spreads the lobe-bottom error that
    the ±0.015 rad limit forces: calm 120 s J 0.0026 → 0.0020 in docs/results.md."""
    _, without = fly(ctrl={"preview_horizon": 0.0})
    _, with_preview = calm
    assert with_preview["mean_tracking_error"] < 0.85 * without["mean_tracking_error"]
    assert with_preview["max_tracking_error"] < without["max_tracking_error"]


def test_reversed_flight_direction_does_not_saturate_in_calm_air(calm):
    """The same figure eight flown the other way (reference_direction = reversed, θ0 + π): it
    dives through the crossing and climbs the outer sides, where the steering demand fits the
    ±0.015 rad authority (measured 60 s: J 0.00021, max 0.0009, |u| ≤ 0.0138, against the
    thesis direction's J 0.0018; over 120 s 26 % of the time at the limit; docs/results.md)."""
    cl, s = fly(ctrl={"reference_direction": "reversed"})
    _, thesis = calm
    assert s["status"] == "completed" and s["held_commands"] == 0
    assert s["settle_s"] is not None and s["settle_s"] < 25.0 and s["cycles"] > 1.5
    assert s["mean_tracking_error"] < 0.2 * thesis["mean_tracking_error"]
    assert s["max_tracking_error"] < 0.002
    assert np.max(np.abs(cl.record.steering)) < 0.95 * LIMIT  # never at the limit
    # it flies the thesis' curve: every sample after settling lies on it (nearest point)
    rev = cl.controller.reference
    t = np.array(cl.record.stamp_ns) * 1e-9
    gamma = np.array(cl.record.gamma)[t >= s["settle_s"]]
    table = FigureEight().sample(4096)
    nearest = np.min(np.linalg.norm(gamma[:, None, :] - table[None, :, :], axis=-1), axis=1)
    assert rev.reverse and np.max(nearest) < 0.002


def test_a_lower_figure_eight_tracks_better_in_calm_air(calm):
    """Started 5° lower, the same reference meets more radial wind (6 cos w cos v m/s): the kite
    flies faster against the same gravity, so less of the lap is beyond the steering authority
    (measured 60 s: J 0.00086, max 0.0043 at 25° against 0.0018, 0.0099 at 30°; docs/results.md,
    "Reference design")."""
    el = np.radians(25.0)
    d = {"simulation": {"duration": 60.0}, "controller": {"reference_elevation": el}}  # the kite starts on it
    cl = ClosedLoop(SimulationConfig.from_dict(d))
    cl.run()
    low, (_, thesis) = cl.summary(), calm
    assert low["status"] == "completed" and low["cycles"] > 1.5
    elevations = np.degrees(np.arcsin(np.array(cl.record.reference)[:, 2]))
    assert elevations.min() == pytest.approx(25.0 - 5.294, abs=0.01)  # the curve moved down with its start
    assert low["mean_tracking_error"] < 0.6 * thesis["mean_tracking_error"]
    assert low["max_tracking_error"] < thesis["max_tracking_error"]
