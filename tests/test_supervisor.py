"""The model-predictive supervisor (kite_controller.supervisor) and its prediction model
(kite_sim.predictor): the model starts at what was measured, a zero bias is the law itself
bit for bit, the choice is the cheapest rollout, the bias moves e by exactly P b_θ + I b_μ,
and in turbulence the supervised law tracks better than the law alone."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from kite_controller import make_controller
from kite_controller.adaptive import TUNED_VALUES
from kite_controller.supervisor import CRASH_COST, ModelPredictiveSupervisor
from kite_msgs_py.config import ConfigError
from kite_msgs_py.frames import matrix_from_quaternion
from kite_sim.predictor import PlantPredictor
from kite_sim.runner import ClosedLoop, SimulationConfig

TURBULENCE = {"model": "simplified_dryden", "sigma_longitudinal": 1.2, "sigma_lateral": 1.2,
              "sigma_vertical": 1.2, "correlation_rate": 1.0}


def _cfg(duration, seed=0, turbulence=False, **ctrl):
    d = {"simulation": {"duration": duration, "seed": seed}, "controller": ctrl}
    if turbulence:
        d["turbulence"] = dict(TURBULENCE)
    return SimulationConfig.from_dict(d)


def _flown(duration, seed=0, turbulence=False, **ctrl) -> ClosedLoop:
    cl = ClosedLoop(_cfg(duration, seed, turbulence, **ctrl))
    cl.run()
    return cl


def _last_measurement(cl: ClosedLoop):
    """The measurement set the sensors would give of the plant now (ideal sensors)."""
    stamp = cl.now_ns + 1
    cl.sensors.take(cl.plant.sample(), stamp_ns=stamp)
    (m,) = cl.sensors.release(stamp)
    return m


@pytest.mark.parametrize("seed, duration", [(3, 25.0), (10, 16.5)])
def test_the_model_starts_at_what_was_measured(seed, duration):
    """Seed 3 at 25 s (taut line) and seed 10 at 16.5 s (the kite 0.14 m nearer than the
    tether's rest length, where a slack start once left the pod element 10 % overstretched)."""
    cl = _flown(duration, seed=seed, turbulence=True)
    m = _last_measurement(cl)
    cfg = cl.config
    in_effect = cl.record.steering[-2]  # the last answer is applied after the sample: not in its r''
    model = PlantPredictor(cfg.plant, cfg.wind, 1.0).start(m, in_effect)
    got = model.measurement(m.stamp_ns)
    # kite state exact; the gust is the measured one, so the apparent wind is too; the pod
    # lies in the body x-z plane, so the attitude the model reads is the measured one
    np.testing.assert_allclose(got.position, m.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.velocity, m.velocity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.apparent_wind, m.apparent_wind, rtol=0, atol=1e-9)
    np.testing.assert_allclose(matrix_from_quaternion(got.attitude), matrix_from_quaternion(m.attitude), atol=1e-9)
    # the pod's lean and stretch are fitted to the measured acceleration: the angle of attack
    # the attitude does not show comes out as the plant's (a pod opposite body z gave α = θ_p
    # and 54 kN in its element, the acceleration 130-320 m/s² off)
    assert np.linalg.norm(got.acceleration - m.acceleration) < 1.0  # m/s²
    assert model.plant.sample().angle_of_attack == pytest.approx(cl.plant.sample().angle_of_attack, abs=0.01)
    # the tether is straight, of the configured rest length, so it pulls: the kite stays on it
    assert model.plant.tether_length == pytest.approx(cfg.plant.tether.length, rel=1e-12)
    assert model.advance(in_effect, 1.0)
    assert abs(np.linalg.norm(model.measurement(0).position) - np.linalg.norm(m.position)) < 5.0


def test_the_forecast_gust_decays_at_the_correlation_rate():
    cl = _flown(5.0, seed=4, turbulence=True)
    m = _last_measurement(cl)
    model = PlantPredictor(cl.config.plant, cl.config.wind, 2.0).start(m, cl.plant.steering)
    wind = model.plant.wind
    t = m.stamp_ns * 1e-9
    r = np.asarray(m.position)
    g_now = wind.segment(t, t + 0.1).at(r, t) - np.array([cl.config.wind.speed, 0.0, 0.0])
    g_later = wind.segment(t + 1.0, t + 1.1).at(r, t + 1.0) - np.array([cl.config.wind.speed, 0.0, 0.0])
    np.testing.assert_allclose(g_now, m.apparent_wind + m.velocity - [cl.config.wind.speed, 0, 0], atol=1e-9)
    np.testing.assert_allclose(g_later, g_now * math.exp(-2.0), atol=1e-9)


def test_zero_biases_fly_the_law_bit_for_bit():
    plain = _flown(20.0, seed=5, turbulence=True)
    sup = _flown(20.0, seed=5, turbulence=True, supervisor="model_predictive", supervisor_start=5.0,
                 supervisor_turn_bias=0.0, supervisor_lateral_bias=0.0)
    assert isinstance(sup.controller, ModelPredictiveSupervisor)
    assert sup.controller.candidates == [(0.0, 0.0)]
    assert sup.controller.plans == 31  # every 0.5 s from the sample at 5 s to the one at 20 s
    assert sup.controller.biased_plans == 0
    assert sup.record.steering == plain.record.steering
    assert sup.summary()["mean_tracking_error"] == plain.summary()["mean_tracking_error"]


def test_the_choice_is_the_cheapest_rollout_and_the_law_wins_ties():
    cl = _flown(25.0, seed=7, turbulence=True, supervisor="model_predictive", supervisor_start=20.0)
    sup = cl.controller
    assert len(sup.candidates) == 9 and sup.candidates[0] == (0.0, 0.0)
    assert sup.plans == 11  # samples at 20, 20.5, ..., 25 s
    costs = sup.last_costs
    best = min(range(9), key=costs.__getitem__)
    expected = sup.candidates[0 if costs[0] <= costs[best] else best]
    assert sup.law.bias == expected
    # a rollout costs at most CRASH_COST per sample and at least 0
    assert all(0.0 <= c <= CRASH_COST * 40 for c in costs)


def test_the_bias_moves_e_by_exactly_p_b_theta_plus_i_b_mu():
    cl = _flown(25.0, seed=2)
    m = _last_measurement(cl)
    law = cl.controller
    twin = copy.deepcopy(law)
    twin.set_bias(0.1, 0.004)
    e0 = law.update(m).tracking_values()["tracking_error"]
    e1 = twin.update(m).tracking_values()["tracking_error"]
    cfg = law.config
    assert e1 == pytest.approx(e0 - cfg.P * 0.1 - cfg.I * 0.004, abs=1e-15)
    assert twin.bias == (0.1, 0.004) and law.bias == (0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        twin.set_bias(math.nan, 0.0)


def test_the_supervised_law_tracks_better_in_turbulence():
    """σ = 1.2, δ = 1, seed 1 over 60 s (one of the seeds with lulls at the lobe bottoms): the
    supervisor lowers J of (5.2) by more than 5 % (measured 0.0126 → 0.0115; over 120 s it is
    better on all of seeds 1–10, docs/results.md)."""
    plain = _flown(60.0, seed=1, turbulence=True).summary()
    sup = _flown(60.0, seed=1, turbulence=True, supervisor="model_predictive").summary()
    assert plain["status"] == sup["status"] == "completed"
    assert sup["mean_tracking_error"] < 0.95 * plain["mean_tracking_error"]
    assert sup["supervisor_plans"] == 97 and 0 < sup["supervisor_biased_plans"] < 97  # from 12 s to 60 s
    assert sup["supervisor_failed_plans"] == 0


def test_supervisor_settings_are_validated():
    with pytest.raises(ConfigError, match=r"supervisor_horizon = 0\.2 is out of range: must be >= supervisor_period"):
        make_controller("adaptive", {"supervisor": "model_predictive", "supervisor_horizon": 0.2})
    with pytest.raises(ConfigError, match="supervisor"):
        make_controller("adaptive", {"supervisor": "mpc"})
    with pytest.raises(ConfigError, match=r"simulation.reel_speed = 2.0 is out of range: must be 0"):
        SimulationConfig.from_dict({"simulation": {"reel_speed": 2.0}, "controller": {"supervisor": "model_predictive"}})
    with pytest.raises(ValueError, match="adaptive law"):
        ModelPredictiveSupervisor(make_controller("pi"), None)
    # the default flies the law alone
    assert not isinstance(_cfg(1.0).make_controller(), ModelPredictiveSupervisor)
    assert TUNED_VALUES.get("supervisor", "none") == "none"


def test_the_model_file_gives_the_prediction_model(tmp_path):
    from kite_sim.predictor import load_model

    f = tmp_path / "model.yaml"
    f.write_text("plant: {kite: {mass: 15.0}}\nwind: {speed: 7.0}\nsimulation: {duration: 3}\n")
    plant, wind = load_model(str(f))
    assert plant.kite.mass == 15.0 and wind.speed == 7.0
    sup = _cfg(1.0, supervisor="model_predictive", supervisor_model=str(f)).make_controller()
    assert sup.predictor.plant_config.kite.mass == 15.0 and sup.predictor.wind_config.speed == 7.0
    f.write_text("plant: {kite: {mass: -1}}\nwind: {}\n")
    with pytest.raises(ConfigError, match=r"kite.mass = -1 is out of range"):
        load_model(str(f))
    with pytest.raises(ConfigError, match="does not exist"):
        load_model(str(tmp_path / "missing.yaml"))
    for text, missing in (("foo: 1\n", "plant"), ("plant: 5\nwind: {}\n", "plant"), ("plant: {}\nwind: [1, 2]\n", "wind")):
        f.write_text(text)
        with pytest.raises(ConfigError, match=f"has no {missing} section"):
            load_model(str(f))
    f.write_text("- 1\n")
    with pytest.raises(ConfigError, match="must hold a mapping"):
        load_model(str(f))
    f.write_text("plant: {kite: 5}\nwind: {}\n")  # once passed through, to fail in the plant
    with pytest.raises(ConfigError, match=r"plant.kite = 5 is not allowed: must be a mapping of kite settings"):
        load_model(str(f))
    f.write_bytes(b"plant: {}\nwind: {speed: \xff}\n")
    with pytest.raises(ConfigError, match="is not UTF-8 text"):
        load_model(str(f))


def test_kite_fly_refuses_the_supervisor_for_pi_and_reeling(capsys):
    from kite_sim.cli.fly import main

    assert main(["--transport", "inprocess", "--supervise", "--controller", "pi", "--duration", "1"]) == 2
    assert "needs the adaptive law" in capsys.readouterr().err
    assert main(["--transport", "inprocess", "--supervise", "--reel-speed", "1", "--duration", "1"]) == 2
    assert "constant tether length" in capsys.readouterr().err


def test_cross_track_follows_the_lobe_being_flown():
    ref = make_controller("adaptive").reference
    index = ref.table_index(ref.gamma(0.1))
    assert index == round(0.1 / ref.step)
    # a point on the curve further on: found within the window, within a table step (0.1 is off the grid)
    k, d = ref.cross_track(index, ref.gamma(0.1 + 100 * ref.step))
    assert k == index + 100 and d < ref.step
    # off the curve by 0.01 along the normal: distance 0.01
    g = ref.gamma(0.3)
    t = ref.tangent(0.3)
    n = np.cross(g, t)
    k, d = ref.cross_track(ref.table_index(g), (g + 0.01 * n) / np.linalg.norm(g + 0.01 * n))
    assert d == pytest.approx(0.01, rel=1e-3)


class _BrokenPredictor:
    def start(self, measurement, steering):
        raise RuntimeError("model blew up")


def test_a_failing_model_leaves_the_law_flying_and_is_counted():
    plain = _flown(16.0, seed=5, turbulence=True)
    cfg = _cfg(16.0, seed=5, turbulence=True)
    cl = ClosedLoop(cfg)
    cl.controller = ModelPredictiveSupervisor(
        make_controller("adaptive", {**cfg.controller_settings(), "supervisor_start": 10.0}), _BrokenPredictor())
    cl.run()
    assert cl.controller.failed_plans == 13 and cl.controller.plans == 0  # 10 s, 10.5 s, ..., 16 s
    assert cl.record.steering == plain.record.steering


def test_the_lap_position_is_searched_afresh_after_a_gap():
    cl = _flown(30.0, seed=2)
    sup = ModelPredictiveSupervisor(make_controller("adaptive", {"supervisor_start": 1e6}), _BrokenPredictor())
    m = _last_measurement(cl)
    sup.update(m)
    ref = sup.reference
    far = ref.gamma(ref.closest(m.position / np.linalg.norm(m.position)) + 0.5 * ref.length)
    later = dataclasses.replace(m, stamp_ns=m.stamp_ns + 2_000_000_000, position=far * np.linalg.norm(m.position))
    sup.update(later)
    assert sup._index == ref.table_index(far)  # half a lap on: beyond any window
