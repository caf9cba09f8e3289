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


def test_the_model_flies_the_same_from_a_wall_clock_stamp_as_from_sim_time():
    """On hardware the stamps are wall time, ~1.8e18 ns: a model run on that absolute time had
    a float64 resolution of 2.4e-7 s, coarser than the integrator's smallest step, and one
    plan ran on for the rest of a flight (kite-fly --realtime --wall-clock). The model keeps
    its own clock from 0, so the stamp changes nothing: the same flight to the bit."""
    cl = _flown(25.0, seed=3, turbulence=True)
    m = _last_measurement(cl)
    wall = dataclasses.replace(m, stamp_ns=1_798_091_102_546_336_979)
    predictor = PlantPredictor(cl.config.plant, cl.config.wind, 1.0)
    flights = []
    for start in (m, wall):
        model = predictor.start(start, cl.plant.steering)
        for u in (0.015, -0.015, 0.0, 0.01):
            assert model.advance(u, 1.0)
        flights.append(model.measurement(start.stamp_ns))
    for a, b in zip(dataclasses.astuple(flights[0])[1:], dataclasses.astuple(flights[1])[1:]):
        np.testing.assert_array_equal(a, b)


def test_the_forecast_gust_decays_at_the_correlation_rate():
    cl = _flown(5.0, seed=4, turbulence=True)
    m = _last_measurement(cl)
    model = PlantPredictor(cl.config.plant, cl.config.wind, 2.0).start(m, cl.plant.steering)
    wind = model.plant.wind
    t = model.plant.time  # the model's own clock, from 0 at the measurement
    assert t == 0.0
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
    # due every 0.5 s from the sample at 5 s to the one at 20 s, each in effect 0.4 s
    # (supervisor_delay) later: the one due at 20 s is still being made
    assert sup.controller.plans == 30
    assert sup.controller.biased_plans == 0
    assert sup.record.steering == plain.record.steering
    assert sup.summary()["mean_tracking_error"] == plain.summary()["mean_tracking_error"]


def test_the_choice_is_the_cheapest_rollout_and_the_law_wins_ties():
    cl = _flown(25.0, seed=7, turbulence=True, supervisor="model_predictive", supervisor_start=20.0)
    sup = cl.controller
    assert len(sup.candidates) == 9 and sup.candidates[0] == (0.0, 0.0)
    assert sup.plans == 10  # due at 20, 20.5, ..., 25 s; the last one takes effect after the run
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
    supervisor lowers J of (5.2) by more than 5 % (measured 0.0126 → 0.0114; over 120 s it is
    better on all of seeds 1–10, docs/results.md)."""
    plain = _flown(60.0, seed=1, turbulence=True).summary()
    sup = _flown(60.0, seed=1, turbulence=True, supervisor="model_predictive").summary()
    assert plain["status"] == sup["status"] == "completed"
    assert sup["mean_tracking_error"] < 0.95 * plain["mean_tracking_error"]
    assert sup["supervisor_plans"] == 96 and 0 < sup["supervisor_biased_plans"] < 96  # due 12 s ... 59.5 s
    assert sup["supervisor_failed_plans"] == 0 and sup["supervisor_dropped_plans"] == 0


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
    with pytest.raises(ConfigError, match=r"^supervisor_model .*model.yaml': plant.kite.mass = -1 is out of range"):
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


def _supervised_by(duration, seed, predictor=None, executor=None, cls=ModelPredictiveSupervisor, **ctrl):
    """A σ = 1.2 run of the law (settings ``ctrl``) under ``cls`` with ``predictor`` (default:
    the run's own plant and wind) and ``executor``, before it flies (``cl.run()``)."""
    cfg = _cfg(duration, seed=seed, turbulence=True)
    cl = ClosedLoop(cfg)
    law = make_controller("adaptive", {**cfg.controller_settings(), **ctrl})
    if predictor is None:
        predictor = PlantPredictor(cfg.plant, cfg.wind, law.config.supervisor_gust_rate)
    cl.controller = cls(law, predictor, executor)
    return cl


def test_a_failing_model_leaves_the_law_flying_and_is_counted():
    plain = _flown(16.0, seed=5, turbulence=True)
    cl = _supervised_by(16.0, 5, _BrokenPredictor(), supervisor_start=10.0)
    cl.run()
    assert cl.controller.failed_plans == 12 and cl.controller.plans == 0  # due 10 s, 10.5 s, ..., 15.5 s
    assert cl.record.steering == plain.record.steering


def test_the_lap_position_is_searched_afresh_after_a_gap():
    cl = _flown(30.0, seed=2)
    sup = ModelPredictiveSupervisor(make_controller("adaptive", {"supervisor_start": 1e6}), _BrokenPredictor())
    m = _last_measurement(cl)
    sup.update(m)
    ref = sup.reference
    far = ref.gamma(ref.closest(m.position / np.linalg.norm(m.position)) + 0.5 * ref.length)
    later = dataclasses.replace(m, stamp_ns=m.stamp_ns + 2_000_000_000, position=far * np.linalg.norm(m.position))
    out = sup.update(later)
    # half a lap on, beyond any window: the law's own place on the lap, as it re-acquired
    # (by its heading too; the nearest table point alone could take the other lobe)
    assert sup._index == ref.index_of(out.corrected_path_length)
    assert abs(sup._index - ref.table_index(far)) < 0.01 * len(ref.sample(4096))


class _RecordingSupervisor(ModelPredictiveSupervisor):
    """Notes, at every fresh sample, whether a choice was just started and the bias in effect
    when the law answered."""

    def update(self, m):
        before = self.plans + self.failed_plans
        out = super().update(m)
        self.log.append((int(m.stamp_ns), self._pending is not None, self.plans + self.failed_plans - before,
                         self.law.bias))
        return out


def _delayed(duration, delay, executor=None, **ctrl):
    cl = _supervised_by(duration, 2, executor=executor, cls=_RecordingSupervisor, supervisor_start=10.0,
                        supervisor_delay=delay, **ctrl)
    cl.controller.log = []
    cl.run()
    return cl


def test_a_delayed_choice_takes_effect_exactly_d_samples_later_and_a_worker_gives_the_same_commands():
    from concurrent.futures import ThreadPoolExecutor

    inline = _delayed(14.0, 0.25)  # 0.25 s at 10 Hz: rounded up to 3 samples
    sup = inline.controller
    assert sup.delay_samples == 3
    log = sup.log
    due = [i for i, (_, pending, _, _) in enumerate(log) if pending and not log[i - 1][1]]
    done = [i for i, (_, _, made, _) in enumerate(log) if made]
    assert len(due) == 9 and [log[i][0] for i in due][:2] == [10_000_000_000, 10_500_000_000]  # 10, 10.5, ..., 14 s
    assert done == [i + 3 for i in due[:len(done)]] and len(done) == 8  # the one due at 14 s is still pending
    assert sup.plans == 8 and sup.biased_plans > 0 and sup.failed_plans == 0
    # the bias changes only at the samples where a choice took effect
    changes = [i for i in range(1, len(log)) if log[i][3] != log[i - 1][3]]
    assert set(changes) <= set(done) and changes
    with ThreadPoolExecutor(max_workers=1) as pool:
        worker = _delayed(14.0, 0.25, executor=pool)
    assert worker.record.steering == inline.record.steering
    assert worker.controller.last_costs == sup.last_costs
    assert len(worker.controller.plan_wait_s) == 8


def test_a_choice_that_takes_effect_at_once_is_the_inline_choice():
    """supervisor_delay 0 (the default) chooses at the sample it is due at, before the law
    answers it: an executor is not used, and the commands are those without one."""
    from concurrent.futures import ThreadPoolExecutor

    class Refusing(ThreadPoolExecutor):
        def submit(self, *args, **kwargs):
            raise AssertionError("a choice that acts at once was sent to the worker")

    plain = _delayed(12.0, 0.0)
    with Refusing(max_workers=1) as pool:
        worker = _delayed(12.0, 0.0, executor=pool)
    assert worker.controller.plans == plain.controller.plans == 5 and worker.controller.failed_plans == 0
    done = [i for i, (_, pending, made, _) in enumerate(plain.controller.log) if made]
    assert [plain.controller.log[i][0] for i in done] == [10_000_000_000, 10_500_000_000, 11_000_000_000,
                                                         11_500_000_000, 12_000_000_000]
    assert not any(pending for _, pending, _, _ in plain.controller.log)
    assert worker.record.steering == plain.record.steering


def test_a_model_that_fails_in_the_worker_is_counted_when_the_choice_was_due():
    from concurrent.futures import ThreadPoolExecutor

    plain = _flown(13.0, seed=5, turbulence=True)
    with ThreadPoolExecutor(max_workers=1) as pool:
        cl = _supervised_by(13.0, 5, _BrokenPredictor(), pool, supervisor_start=10.0, supervisor_delay=0.2)
        cl.run()
    assert cl.controller.failed_plans == 6 and cl.controller.plans == 0  # due 10, ..., 12.5 s; 13 s still pending
    assert cl.record.steering == plain.record.steering


def test_the_delay_must_be_shorter_than_the_period():
    with pytest.raises(ConfigError, match=r"supervisor_delay = 0\.5 is out of range: must be < supervisor_period = 0\.5"):
        make_controller("adaptive", {"supervisor": "model_predictive", "supervisor_delay": 0.5})
    with pytest.raises(ConfigError, match=r"supervisor_delay = -0\.1 is out of range"):
        make_controller("adaptive", {"supervisor_delay": -0.1})


class _SegmentModel:
    """Records what it is flown: (command, seconds) per advance."""

    def __init__(self):
        self.segments = []

    def copy(self):
        twin = _SegmentModel()
        twin.segments = list(self.segments)
        return twin

    def advance(self, steering, dt):
        self.segments.append((steering, dt))
        return True


def test_the_model_is_flown_each_command_the_dead_time_after_the_stamp_it_answers():
    from kite_controller.supervisor import _Flight

    ms = 1_000_000
    # D = 130 ms at 10 Hz: the command answering the sample at 0 acts at 130 ms, in the second
    # interval; two commands already sent act at 30 ms and 100 ms (the latter over [100, ...))
    flight = _Flight(_SegmentModel(), 0.001, [(30 * ms, 0.002), (100 * ms, 0.003)], 130 * ms)
    assert flight.fly(0, 0.010, 0.1, 100 * ms)
    assert flight.fly(100 * ms, 0.020, 0.1, 100 * ms)
    assert flight.fly(200 * ms, 0.030, 0.1, 100 * ms)
    got = [(u, round(dt, 12)) for u, dt in flight.model.segments]
    assert got == [(0.001, 0.03), (0.002, 0.07), (0.003, 0.03), (0.010, 0.07), (0.010, 0.03), (0.020, 0.07)]
    assert sum(dt for _, dt in flight.model.segments) == pytest.approx(0.3, abs=1e-15)
    assert list(flight.queue) == [(330 * ms, 0.030)]
    # no dead time: each command flies the whole interval after the sample it answers, as one step
    now = _Flight(_SegmentModel(), 0.001, [], 0)
    now.fly(0, 0.010, 0.1, 100 * ms)
    now.fly(100 * ms, 0.020, 0.1, 100 * ms)
    assert now.model.segments == [(0.010, 0.1), (0.020, 0.1)]


def test_the_law_reports_the_commands_in_flight_under_its_dead_time():
    cl = _flown(20.0, seed=2, dead_time=0.25)
    law = cl.controller
    stamp = cl.record.stamp_ns[-1]
    u, later = law.commands_in_flight(stamp)
    sent = cl.record.steering
    # answers to the samples at 19.8 and 19.9 s act at 20.05 and 20.15 s, after the last stamp
    # (20 s; its own answer too, at 20.25 s); the one answering 19.7 s acts from 19.95 s on
    assert [t for t, _ in later] == [stamp + 50_000_000, stamp + 150_000_000, stamp + 250_000_000]
    assert [c for _, c in later] == sent[-3:]
    assert u == sent[-4]
    plain = _flown(5.0, seed=2).controller
    assert plain.commands_in_flight(0) == (plain.steering, []) and plain.dead_time_ns == 0
    # D a whole number of samples: the answer to the sample 0.2 s back acts at this very stamp,
    # which the sample does not show yet (its acceleration is from before): it is still in flight
    whole = _flown(20.0, seed=2, dead_time=0.2)
    stamp = whole.record.stamp_ns[-1]
    u, later = whole.controller.commands_in_flight(stamp)
    assert [t for t, _ in later] == [stamp, stamp + 100_000_000, stamp + 200_000_000]
    assert [c for _, c in later] == whole.record.steering[-3:] and u == whole.record.steering[-4]


def test_a_choice_made_before_a_gap_is_dropped():
    """A choice due just before the measurements stop is not put into effect after they return
    (> measurement_timeout later): the flight it was made for is gone."""
    cl = _flown(30.0, seed=2)
    law = make_controller("adaptive", {"supervisor_start": 0.0, "supervisor_delay": 0.3})
    sup = ModelPredictiveSupervisor(law, PlantPredictor(cl.config.plant, cl.config.wind, 1.0))
    m = _last_measurement(cl)
    sup.update(m)  # the first sample: a choice is due (supervisor_start 0) and starts
    assert sup._pending is not None and sup.plans == 0
    later = dataclasses.replace(m, stamp_ns=m.stamp_ns + 2_000_000_000)
    sup.update(later)
    assert sup.plans == 0 and sup.failed_plans == 0  # dropped, not put into effect
    assert sup.dropped_plans == 1  # and counted
    # the law re-acquires at this set: the next choice a period later, from the law settled
    # on its curve (a copy of the law before the acquisition planned towards the old curve)
    assert sup._pending is None and sup._next_plan_ns == later.stamp_ns + 500_000_000
    for k in range(1, 6):
        sup.update(dataclasses.replace(m, stamp_ns=later.stamp_ns + k * 100_000_000))
    assert sup._pending is not None and sup._pending[0] == later.stamp_ns + 800_000_000  # a fresh one
    sup.cancel()  # as a rebuilt node does with the old supervisor
    assert sup.dropped_plans == 2 and sup._pending is None
    sup.cancel()  # nothing pending: nothing dropped
    assert sup.dropped_plans == 2
    sup.reset()
    assert sup.dropped_plans == 0


class _NeverDone:
    """An executor whose choices never finish (a hung worker)."""

    def __init__(self):
        self.futures = []

    def submit(self, fn, *args, **kwargs):
        from concurrent.futures import Future

        self.futures.append(Future())
        return self.futures[-1]


def test_in_sim_time_a_hung_worker_costs_the_wait_limit_per_choice_and_the_law_flies_on():
    """A finite wait limit (kite-controller in sim time: SIM_TIME_PLAN_WAIT_S) against a
    worker that never finishes: each choice is waited for that long, then dropped and counted
    as late; the run completes and flies as the law alone."""
    import time as _time

    plain = _flown(13.0, seed=5, turbulence=True)
    hung = _NeverDone()
    cl = _supervised_by(13.0, 5, executor=hung, supervisor_start=10.0)
    cl.controller.wait_limit_s = 0.02
    t0 = _time.perf_counter()
    cl.run()
    sup = cl.controller
    assert sup.late_plans == 6 and sup.plans == 0
    assert min(list(sup.plan_wait_s)[-6:]) >= 0.02 and _time.perf_counter() - t0 >= 6 * 0.02
    assert cl.record.steering == plain.record.steering


def test_on_a_wall_clock_a_late_choice_is_dropped_and_the_law_flies_on():
    """wait_limit_s = 0 (kite-controller off sim time): a choice not ready when it is to take
    effect is cancelled and counted, the sample is answered at once, and the law flies as if
    unsupervised."""
    plain = _flown(13.0, seed=5, turbulence=True)
    hung = _NeverDone()
    cl = _supervised_by(13.0, 5, executor=hung, supervisor_start=10.0)
    cl.controller.wait_limit_s = 0.0
    cl.run()
    sup = cl.controller
    assert sup.late_plans == 6 and sup.plans == 0 and sup.failed_plans == 0  # due 10 ... 12.5 s; 13 s pending
    assert sup.dropped_plans == 0  # late is not dropped
    assert len(hung.futures) == 7 and all(f.cancelled() for f in hung.futures[:6])
    assert cl.record.steering == plain.record.steering


class _CountingPredictor:
    """Counts the choices started (each fails at once: no model)."""

    def __init__(self):
        self.stamps = []

    def start(self, measurement, steering):
        self.stamps.append(int(measurement.stamp_ns))
        raise RuntimeError("no model")


def test_the_choices_keep_their_cadence_under_jittered_stamps():
    """A review: the next choice was scheduled from the jittered stamp itself, so a sample 1 ns
    early put every later choice a sample later (179 choices in 100 s instead of 200)."""
    cl = _flown(20.0, seed=2)
    m = _last_measurement(cl)
    counting = _CountingPredictor()
    sup = ModelPredictiveSupervisor(make_controller("adaptive", {"supervisor_start": 0.0, "supervisor_delay": 0.0}),
                                    counting)
    rng = np.random.default_rng(0)
    t0 = m.stamp_ns
    for k in range(1000):  # 100 s at 10 Hz, each stamp within ±0.5 ms of its instant
        stamp = t0 + k * 100_000_000 + int(rng.integers(-500_000, 500_001))
        sup.update(dataclasses.replace(m, stamp_ns=stamp))
    assert len(counting.stamps) == 200 and sup.failed_plans == 200
    # a lost sample at the instant due: the choice at the next, the cadence from there
    sup.reset()
    counting.stamps.clear()
    for k in [0, 1, 2, 3, 4, 6, 7, 8, 9, 10, 11, 12]:  # the sample at 0.5 s lost
        sup.update(dataclasses.replace(m, stamp_ns=t0 + k * 100_000_000))
    assert counting.stamps == [t0, t0 + 600_000_000, t0 + 1_100_000_000]


def test_no_choice_is_planned_from_a_set_the_law_refuses_and_it_is_made_at_the_next():
    """A review: a choice was planned from any finite set, one the law holds for (an implausible
    path speed: a spiked pitot or INS sample) too, from a wild forecast; and with the choice
    acting at once it was put into effect. The supervisor asks the law first, and neither plans
    from such a set nor moves its lap point by it."""
    cl = _flown(20.0, seed=2)
    m = _last_measurement(cl)
    for delay in (0.3, 0.0):
        counting = _CountingPredictor()
        sup = ModelPredictiveSupervisor(
            make_controller("adaptive", {"supervisor_start": 0.0, "supervisor_delay": delay}), counting)
        first = sup.update(m)  # the first set: the lap point, and a choice (it fails: no model)
        index = sup._index
        fast = dataclasses.replace(m, stamp_ns=m.stamp_ns + 100_000_000, velocity=m.velocity * 1e3,
                                   position=m.position * 0.5)
        assert first.status == "ok" and sup.update(fast).status == "path_speed_implausible"
        assert counting.stamps == [m.stamp_ns] and sup._index == index and sup.dropped_plans == 0
    # due at a refused set: made at the next accepted one
    counting = _CountingPredictor()
    sup = ModelPredictiveSupervisor(make_controller("adaptive", {"supervisor_start": 0.0, "supervisor_delay": 0.3}),
                                    counting)
    sup.update(dataclasses.replace(m, velocity=m.velocity * 1e3))
    assert counting.stamps == [] and sup._pending is None
    nxt = dataclasses.replace(m, stamp_ns=m.stamp_ns + 100_000_000)
    assert sup.update(nxt).status == "ok"
    assert counting.stamps == [nxt.stamp_ns] and sup._pending[0] == nxt.stamp_ns + 300_000_000


def test_a_model_that_fails_before_the_choice_acts_keeps_the_bias_and_is_counted():
    """A review: a model that crashed or diverged within the delay tied every candidate at the
    crash cost, so the bias went back to none, counted as a choice made."""
    from kite_controller.supervisor import choose_bias

    class _Crashing:
        def start(self, measurement, steering):
            return self

        def copy(self):
            return self

        def advance(self, steering, dt):
            return False

    cl = _flown(20.0, seed=2)
    m = _last_measurement(cl)
    law = make_controller("adaptive", {"supervisor_start": 0.0, "supervisor_delay": 0.3})
    with pytest.raises(RuntimeError, match="crashed or diverged within the 3 sample"):
        choose_bias(law, _Crashing(), m, 0, [(0.0, 0.0), (0.15, 0.0)], 3, 40, 0.1, 100_000_000)
    sup = ModelPredictiveSupervisor(make_controller("adaptive", {"supervisor_start": 0.0, "supervisor_delay": 0.3}),
                                    _Crashing())
    sup.law.set_bias(0.15, 0.006)
    for k in range(4):
        sup.update(dataclasses.replace(m, stamp_ns=m.stamp_ns + k * 100_000_000))
    assert sup.failed_plans == 1 and sup.plans == 0
    assert sup.law.bias == (0.15, 0.006)


def test_the_model_is_not_started_on_a_kite_at_another_distance_than_its_tether():
    """A review: a model of 300 m started on a kite 280 m out (a line reeled in) pulled it in by
    20 m in 4 s, and at 320 m every candidate cost the same: counted as good choices."""
    cl = _flown(20.0, seed=2)
    m = _last_measurement(cl)
    predictor = PlantPredictor(cl.config.plant, cl.config.wind, 1.0)
    predictor.start(m)  # 300 m: flown
    for scale in (280.0 / 300.0, 320.0 / 300.0):
        moved = dataclasses.replace(m, position=m.position * scale)
        with pytest.raises(ValueError, match=r"model's tether 300.0 m long, more than 3% apart"):
            predictor.start(moved)


def test_the_supervisor_needs_the_sensors_rate_in_process():
    with pytest.raises(ConfigError, match=r"controller.rate = 5.0 is out of range for the supervisor with "
                                          r"sensors.rate = 10.0: must equal it"):
        SimulationConfig.from_dict({"controller": {"supervisor": "model_predictive", "rate": 5.0,
                                                   "measurement_timeout": 0.5}})


def test_a_model_that_crashes_at_the_first_step_of_every_candidate_is_a_failed_choice():
    """A review: the tie of every candidate at the crash cost went to the law, the bias reset
    and counted as a choice made."""
    from kite_controller.supervisor import choose_bias

    class _CrashesAfterPrefix:
        def __init__(self):
            self.steps = 0

        def start(self, measurement, steering):
            return self

        def copy(self):
            return self

        def advance(self, steering, dt):
            self.steps += 1
            return self.steps <= 3  # the 3 samples before the choice acts, then nothing

        def measurement(self, stamp_ns):
            return dataclasses.replace(m, stamp_ns=stamp_ns)

    cl = _flown(20.0, seed=2)
    m = _last_measurement(cl)
    law = make_controller("adaptive", {"supervisor_start": 0.0, "supervisor_delay": 0.3})
    with pytest.raises(RuntimeError, match="at the first step of every candidate"):
        choose_bias(law, _CrashesAfterPrefix(), m, 0, [(0.0, 0.0), (0.15, 0.0)], 3, 40, 0.1, 100_000_000)


def test_the_mean_wind_measured_in_flight_replaces_a_model_file_s_wrong_one():
    """A review: the model's mean wind was the model file's, fixed for the flight, and a mean
    wind that drifts on hardware was forecast as a gust decaying at δ. With
    supervisor_mean_wind: measured the sets' wind along ground x is averaged and the model's
    mean scaled to it: a model file saying 5 m/s then flies as one saying the true 6 m/s."""
    from kite_sim.wind import WindConfig

    cl = _flown(20.0, seed=2)
    m = _last_measurement(cl)
    true = PlantPredictor(cl.config.plant, cl.config.wind, 1.0).start(m)
    wrong = PlantPredictor(cl.config.plant, WindConfig(speed=5.0), 1.0)
    told = wrong.start(m, mean_wind_speed=float(m.velocity[0] + m.apparent_wind[0]))
    untold = wrong.start(m)
    for model in (true, told, untold):
        for _ in range(10):
            assert model.advance(0.0, 0.1)
    truth = true.measurement(0).position
    assert np.allclose(told.measurement(0).position, truth, atol=1e-6)
    assert np.linalg.norm(untold.measurement(0).position - truth) > 0.01
    # the supervisor's average of the sets' wind: calm air, ideal sensors, exactly the 6 m/s
    law = make_controller("adaptive", {"supervisor_mean_wind": "measured", "supervisor_start": 1e6})
    sup = ModelPredictiveSupervisor(law, wrong)
    for k in range(50):
        sup.update(dataclasses.replace(m, stamp_ns=m.stamp_ns + k * 100_000_000))
    assert sup.mean_wind_speed == pytest.approx(6.0, abs=1e-9)
    assert ModelPredictiveSupervisor(make_controller("adaptive", {}), wrong).mean_wind_speed is None
