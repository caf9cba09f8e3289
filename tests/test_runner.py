"""The in-process closed loop: schedule, determinism, tracking, run directory and bag."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from ros_domains import next_domain

from kite_msgs_py import topics
from kite_msgs_py.cdr import float64_from_cdr
from kite_msgs_py.bag import read_messages
from kite_msgs_py.config import ConfigError
from kite_sim.runner import ClosedLoop, RunSettings, SimulationConfig, load_simulation_config
from kite_sim.rundir import run_to_directory
from kite_sim.sensors import SensorConfig
from kite_sim.turbulence import TurbulenceConfig


def config(**settings) -> SimulationConfig:
    return SimulationConfig(settings=RunSettings(**settings))


def test_adaptive_law_tracks_the_figure_eight_without_turbulence():
    loop = ClosedLoop(config(duration=60.0)).run()
    s = loop.summary()
    assert s["status"] == "completed"
    assert s["settle_s"] is not None and s["settle_s"] < 30.0
    assert s["cycles"] > 1.0
    # tracking, not just flying: mean chord error after settling below 2 % of the radius
    assert s["mean_tracking_error"] < 0.02
    u = np.array(loop.record.steering)
    assert np.max(np.abs(u)) <= 0.015 + 1e-15
    assert np.max(np.abs(np.diff(u))) <= 0.05 * 0.1 + 1e-12


def test_same_seed_gives_identical_runs_and_another_seed_does_not():
    turbulent = TurbulenceConfig(model="simplified_dryden", sigma_longitudinal=1.2, sigma_lateral=1.2, sigma_vertical=1.2)
    a = ClosedLoop(config(duration=15.0, seed=4).replace(turbulence=turbulent)).run()
    b = ClosedLoop(config(duration=15.0, seed=4).replace(turbulence=turbulent)).run()
    c = ClosedLoop(config(duration=15.0, seed=5).replace(turbulence=turbulent)).run()
    assert a.record.steering == b.record.steering
    assert np.array_equal(np.array(a.record.truth_position), np.array(b.record.truth_position))
    assert a.record.steering != c.record.steering


def test_measurement_latency_delays_release_by_exactly_its_value():
    cfg = config(duration=3.0).replace(sensors=SensorConfig(latency=0.13))
    loop = ClosedLoop(cfg).run()
    stamps = np.array(loop.record.stamp_ns)
    releases = np.array(loop.record.release_ns)
    assert stamps[0] == 0
    assert np.all(releases - stamps == 130_000_000)
    assert np.all(np.diff(stamps) == 100_000_000)


def test_turbulent_wind_from_yaml_reaches_the_plant(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text(
        "simulation:\n  duration: 5.0\n  controller: adaptive\n  seed: 2\n"
        "turbulence:\n  model: simplified_dryden\n  sigma_longitudinal: 1.2\n  sigma_lateral: 0.6\n"
        "  sigma_vertical: 0.3\n  correlation_rate: 0.5\n"
    )
    cfg = load_simulation_config(path)
    loop = ClosedLoop(cfg).run()
    assert loop.plant.status == "running"
    # the wind the plant flew in is the mean plus the turbulence grid value at the sample time
    sample = loop.plant.sample()
    seg = loop.wind.segment(sample.time, sample.time + 0.1)
    expected = seg.at(sample.position, sample.time)
    np.testing.assert_allclose(sample.wind, expected, rtol=0, atol=1e-12)
    assert abs(sample.wind[0] - 6.0) > 1e-3  # gusts are really there


def test_unknown_section_and_bad_controller_key_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="unknown section 'wheels'"):
        SimulationConfig.from_dict({"wheels": {}})
    with pytest.raises(ConfigError, match="controller"):
        SimulationConfig.from_dict({"controller": {"no_such_gain": 1.0}})


def test_run_directory_has_summary_plots_and_a_bag_with_exact_counts(tmp_path):
    summary = run_to_directory(config(duration=4.0), tmp_path / "run", plots=True)
    loop = summary.pop("_loop")
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    for key in ("status", "duration_s", "settle_s", "mean_tracking_error", "max_tracking_error", "cycles",
                "controller", "seed", "turbulence", "correlation_rate", "latency", "bag"):
        assert key in on_disk
    assert on_disk["status"] == "completed" and on_disk["bag"] == "bag"
    for name in ("trajectory.png", "steering.png", "tracking_error.png", "weights.png"):
        assert (tmp_path / "run" / name).stat().st_size > 1000
    counts: dict[str, int] = {}
    for msg in read_messages(tmp_path / "run" / "bag"):
        counts[msg.topic] = counts.get(msg.topic, 0) + 1
    n = len(loop.record.stamp_ns)
    assert n == 41  # samples at 0, 0.1, ..., 4.0 s
    for topic in topics.MEASUREMENT_TOPICS + (topics.STEERING, topics.REFERENCE, topics.TRACKING, topics.WEIGHTS,
                                              topics.WIND):
        assert counts[topics.absolute(topic)] == n, topic


@pytest.mark.parametrize("viz", [False, True])
def test_same_seed_gives_the_same_bag_byte_for_byte(tmp_path, viz):
    # chunks close on message counts, not on the wall clock (a slow and a fast machine, or
    # two runs minutes apart, would otherwise split them differently); with the view too,
    # whose marker array is written from a zero-padded template (rclpy's serializer leaves
    # its padding uninitialised)
    cfg = config(duration=40.0, seed=7).replace(turbulence=TurbulenceConfig(
        model="simplified_dryden", sigma_longitudinal=1.0, sigma_lateral=1.0, sigma_vertical=1.0))
    for name in ("a", "b"):
        run_to_directory(cfg, tmp_path / name, plots=False, viz=viz)
    a, b = ((tmp_path / n / "bag" / "bag_0.mcap").read_bytes() for n in ("a", "b"))
    assert a == b
    assert (tmp_path / "a" / "bag" / "metadata.yaml").read_text() == (tmp_path / "b" / "bag" / "metadata.yaml").read_text()


def _on_third_chunk(monkeypatch, act) -> dict[str, int]:
    """``act()`` as the run's third chunk starts; returns the count of chunks started."""
    calls = {"n": 0}
    real = ClosedLoop.advance_to

    def act_later(self, target_ns):
        calls["n"] += 1
        if calls["n"] == 3:
            act()
        return real(self, target_ns)

    monkeypatch.setattr(ClosedLoop, "advance_to", act_later)
    return calls


def _interrupt_on_third_chunk(monkeypatch) -> None:
    """Ctrl-C as the run's third chunk starts."""
    def interrupt():
        raise KeyboardInterrupt

    _on_third_chunk(monkeypatch, interrupt)


def _signal_on_third_chunk(monkeypatch, sig: int) -> dict[str, int]:
    """``sig`` to this process as the run's third chunk starts."""
    import os

    return _on_third_chunk(monkeypatch, lambda: os.kill(os.getpid(), sig))


def test_interrupted_run_leaves_a_summary_saying_so_and_a_closed_bag(tmp_path, monkeypatch):
    _interrupt_on_third_chunk(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        run_to_directory(config(duration=30.0), tmp_path / "run", plots=False)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "interrupted" and "KeyboardInterrupt" in summary["status_reason"]
    assert 0.0 < summary["duration_s"] < 30.0
    assert (tmp_path / "run" / "config.yaml").exists()
    stamps = [m for m in read_messages(tmp_path / "run" / "bag") if m.topic == topics.absolute(topics.POSITION)]
    assert len(stamps) == summary["measurements"]


def test_winch_ramps_to_the_reel_speed_in_sample_steps_and_pays_out_their_integral():
    """reel_ramp = 1 s at 10 Hz: ten equal steps at the sample instants 2.0, 2.1, …, 2.9 s; the
    tether then grows by the integral of the commanded speed (2 m/s: 0.1 s × (0.2 + … + 2.0)
    = 1.1 m by t = 3 s, then 2 m/s)."""
    log = []
    cfg = SimulationConfig.from_dict({"simulation": {"duration": 4.0, "reel_speed": 2.0, "reel_start": 2.0,
                                                     "reel_ramp": 1.0}})
    loop = ClosedLoop(cfg, recorder=lambda topic, data, t: log.append((topic, data, t)))
    loop.advance_to(3_000_000_000)
    assert loop.plant.tether_length == pytest.approx(301.1, abs=1e-9)
    loop.run()
    assert loop.plant.tether_length == pytest.approx(303.1, abs=1e-9)
    # winch/reel_speed is the operator's command, once at t = 0 (as on the ROS graph); the
    # winch's speed at each sample is in sim/truth
    assert [(t, float64_from_cdr(d)) for topic, d, t in log if topic == topics.REEL_SPEED] == [(0, 2.0)]
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from kite_msgs_py.conversions import scalars_from_msg

    truth = [scalars_from_msg(deserialize_message(d, JointState)) for topic, d, _ in log if topic == topics.SIM_TRUTH]
    reel = {stamp: values["reel_speed"] for stamp, values in truth}
    assert len(reel) == 41 and all(reel[k * 100_000_000] == 0.0 for k in range(20))
    assert [reel[2_000_000_000 + k * 100_000_000] for k in range(10)] == pytest.approx(
        [0.2 * (k + 1) for k in range(10)], rel=1e-12)
    assert all(reel[k * 100_000_000] == 2.0 for k in range(30, 41))
    with pytest.raises(ConfigError, match="reel_ramp"):
        RunSettings.from_dict({"reel_ramp": -1.0})


def _stateful_winch(start_ns: int, steps: int, instants, samples) -> list[float]:
    """The winch as ClosedLoop stepped it before WinchSchedule: one step at reel_start and at
    each sample instant after it, counted as it went."""
    out, k = [], 0
    for t in instants:
        if t >= start_ns and k < steps and (t == start_ns or t in samples):
            k += 1
        out.append(min(1.0, k / steps) if t >= start_ns else 0.0)
    return out


@pytest.mark.parametrize("start, ramp, rate", [(2.0, 1.0, 10.0), (2.05, 0.35, 10.0), (0.0, 0.0, 10.0),
                                               (0.0, 0.5, 10.0), (1.0 / 3.0, 1.0, 3.0), (7.0, 0.0, 25.0)])
def test_winch_schedule_is_a_pure_function_of_the_instant(start, ramp, rate):
    """fraction(t) equals the count of steps so far (reel_start, then each sample instant after
    it) over N = ⌈ramp·rate⌉, whatever instants the plant stops at; samples on a grid of
    non-integer ns period (3 Hz) included."""
    from kite_sim.runner import WinchSchedule
    from kite_sim.sensors import SensorSuite

    sensors = SensorSuite(SensorConfig(rate=rate))
    winch = WinchSchedule(RunSettings(reel_start=start, reel_ramp=ramp), sensors)
    samples = set(sensors.sample_times_ns(0, 12_000_000_000))
    extra = {winch.start_ns, 1_234_567_891, 5_000_000_001}
    instants = sorted(samples | extra)
    expected = _stateful_winch(winch.start_ns, winch.step_count, instants, samples)
    assert [winch.fraction(t) for t in instants] == expected
    assert winch.step_count == max(1, math.ceil(ramp * rate - 1e-9))
    assert winch.immediate == (start == 0.0 and ramp == 0.0)
    assert winch.event_ns == (None if start == 0.0 else winch.start_ns)
    assert winch.speed(instants[-1], -3.0) == -3.0  # reel-in is the same schedule


def test_winch_schedule_is_exact_at_its_largest_start():
    """reel_start = 1e6 s (its upper bound) at 7 Hz, whose period is no whole ns: the step
    count comes from the exact grid, not from walking a float guess."""
    from kite_sim.runner import WinchSchedule
    from kite_sim.sensors import SensorSuite

    sensors = SensorSuite(SensorConfig(rate=7.0))
    winch = WinchSchedule(RunSettings(reel_start=1e6, reel_ramp=1.0), sensors)
    first = sensors.sample_times_ns(10**15, 10**15 + 10**9)
    assert winch.fraction(10**15 - 1) == 0.0 and winch.fraction(10**15) == pytest.approx(1 / 7)
    assert [winch.fraction(t) for t in first[1:]] == pytest.approx([(k + 2) / 7 for k in range(len(first) - 1)])
    with pytest.raises(ConfigError, match="reel_start"):
        RunSettings.from_dict({"reel_start": 1e300})


def test_tension_winch_law_on_scripted_forces():
    """Before reel_start: 0 whatever the force; then target × clip((F − 2000)/(3000 − 2000), 0, 1),
    reached by steps of at most 2 m/s² / 10 Hz = 0.2 m/s; a negative target reels in."""
    from kite_sim.runner import Winch
    from kite_sim.sensors import SensorSuite

    settings = RunSettings(winch="tension", reel_start=1.0, reel_speed=3.0)
    winch = Winch(settings, SensorSuite(SensorConfig()))
    assert winch.uses_force and not winch.immediate and winch.event_ns == 1_000_000_000
    assert winch.after_sample(900_000_000, 3.0, 5000.0) == 0.0
    got = [winch.after_sample(1_000_000_000 + k * 100_000_000, 3.0, f)
           for k, f in enumerate([5000.0, 5000.0, 2500.0, 2500.0, 2500.0, 1000.0, 2900.0])]
    assert got == pytest.approx([0.2, 0.4, 0.6, 0.8, 1.0, 0.8, 1.0], abs=1e-12)
    assert winch.speed(1_650_000_000, 3.0) == winch.current  # between samples: held
    winch.current = 2.5
    assert winch.after_sample(2_000_000_000, 3.0, 2750.0) == pytest.approx(2.3, abs=1e-12)  # want 2.25, one step
    assert winch.after_sample(2_100_000_000, 3.0, 2750.0) == pytest.approx(2.25, abs=1e-12)
    assert winch.after_sample(2_200_000_000, -1.0, 9000.0) == pytest.approx(2.05, abs=1e-12)  # towards -1
    # within one step it lands exactly on the wanted speed: -13.27 + (20 - -13.27) is 20.000000000000004,
    # which the plant refuses (|v_r| <= 20 m/s)
    fast = Winch(RunSettings(winch="tension", winch_max_acceleration=100.0), SensorSuite(SensorConfig(rate=3.0)))
    fast.current = -13.27
    assert fast.after_sample(10**9, 20.0, 9000.0) == 20.0
    with pytest.raises(ConfigError, match="winch_force_high"):
        RunSettings.from_dict({"winch": "tension", "winch_force_low": 3000.0, "winch_force_high": 3000.0})
    with pytest.raises(ConfigError, match="reel_ramp .* must be 0"):  # it would be silently ignored
        RunSettings.from_dict({"winch": "tension", "reel_ramp": 5.0})


def test_tension_winch_pays_out_where_the_kite_pulls_and_keeps_it_tracking():
    """Calm air, reel_speed 3 m/s as the tension winch's ceiling from 30 s: at every sample the
    speed flown follows the law of the force measured there (exactly, from sim/truth), the
    tether pays out, and the kite keeps tracking (J over the reeling window 0.012 in the probe;
    a constant 2 m/s loses the figure eight, J 0.28)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from kite_msgs_py.conversions import scalars_from_msg

    log = []
    cfg = SimulationConfig.from_dict({"simulation": {"duration": 90.0, "reel_speed": 3.0, "reel_start": 30.0,
                                                     "winch": "tension"}})
    loop = ClosedLoop(cfg, recorder=lambda topic, data, t: log.append((topic, data)) if topic == topics.SIM_TRUTH
                      else None)
    loop.run()
    assert loop.plant.status == "running"
    truth = [scalars_from_msg(deserialize_message(d, JointState))[1] for _, d in log]
    speed = [v["reel_speed"] for v in truth]
    prev = 0.0
    for k, v in enumerate(truth):
        want = 0.0 if k < 300 else 3.0 * min(1.0, max(0.0, (v["ground_force"] - 2000.0) / 1000.0))
        assert v["reel_speed"] == pytest.approx(prev + max(-0.2, min(0.2, want - prev)), abs=1e-12)
        prev = v["reel_speed"]
    assert max(speed[:300]) == 0.0 and max(speed) > 1.0
    assert loop.plant.tether_length - 300.0 > 25.0
    t = np.array(loop.record.stamp_ns) * 1e-9
    err = np.linalg.norm(np.array(loop.record.gamma) - np.array(loop.record.reference), axis=1)
    assert err[t >= 30.0].mean() < 0.02


def test_a_steering_limit_beyond_what_the_simulated_plant_accepts_is_refused():
    """The controller's own bound is generous (hardware actuators differ); the simulated
    plant refuses |u| > 0.5 rad (CONTROL_LIMITS), so a run must not be built with more."""
    SimulationConfig.from_dict({"controller": {"steering_limit": 0.5}})
    with pytest.raises(ConfigError, match=r"controller.steering_limit = 5.0 is out of range for the simulated plant: "
                                          r"must be <= 0.5 \[rad\]"):
        SimulationConfig.from_dict({"controller": {"steering_limit": 5.0}})


def test_every_construction_of_a_simulation_config_validates_the_combination(tmp_path):
    """Not only from_dict: the constructor and replace() refuse what would not fly, with the
    same one line, so a SimulationConfig that exists is one a run can be built from."""
    from kite_sim.runner import RunSettings

    with pytest.raises(ConfigError, match=r"controller.K = -1.0 is out of range"):
        SimulationConfig(controller={"K": -1.0})
    base = SimulationConfig()
    with pytest.raises(ConfigError, match=r"controller.steering_limit = 5.0 is out of range for the simulated plant"):
        base.replace(controller={"steering_limit": 5.0})
    with pytest.raises(ConfigError, match=r"unknown"):  # an adaptive key under the PI law
        base.replace(settings=RunSettings(controller="pi"), controller={"Gamma": 1e4})
    supervised = base.replace(controller={"supervisor": "model_predictive"})
    with pytest.raises(ConfigError, match=r"needs a constant tether length: simulation.reel_speed = 1.0"):
        supervised.replace(settings=supervised.settings.replace(reel_speed=1.0))
    with pytest.raises(ConfigError, match=r"supervisor_model"):
        base.replace(controller={"supervisor": "model_predictive", "supervisor_model": str(tmp_path / "missing.yaml")})
    with pytest.raises(ConfigError, match=r"pumping_power_in = 0.01 is out of range: must be < plant.kite.power_setting"):
        SimulationConfig(settings=RunSettings(winch="pumping", reel_speed=2.0, pumping_power_in=0.01))
    assert base.replace(controller={"K": 2.0}).controller_settings()["K"] == 2.0  # valid changes still go through


@pytest.mark.parametrize("what", ["out_is_a_file", "out_below_a_file", "config_not_yaml", "config_is_a_directory",
                                  "duration_below_1ns"])
def test_cli_bad_paths_and_values_give_one_line_and_status_2(tmp_path, capsys, what):
    from kite_sim.cli.fly import main

    afile = tmp_path / "afile"
    afile.write_text("x")
    bad = tmp_path / "bad.yaml"
    bad.write_text("simulation: {duration: [1\n")
    args = {"out_is_a_file": ["--out", str(afile)], "out_below_a_file": ["--out", str(afile / "run")],
            "config_not_yaml": ["--config", str(bad), "--out", str(tmp_path / "r")],
            "config_is_a_directory": ["--config", str(tmp_path), "--out", str(tmp_path / "r")],
            "duration_below_1ns": ["--duration", "1e-12", "--out", str(tmp_path / "r")]}[what]
    assert main(["--transport", "inprocess", "--no-plots", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("kite-fly: ") and "\n" not in err and "Traceback" not in err


@pytest.mark.parametrize("when", ["before_the_run", "while_the_loop_is_built", "while_the_config_is_written",
                                  "during_the_run", "while_the_plots_are_drawn"])
def test_cli_ctrl_c_gives_one_line_and_status_130(tmp_path, capsys, monkeypatch, when):
    """Ctrl-C while the config is built (no run yet), while the loop is built (the run
    directory kite-fly made goes again: it had kept an open, empty bag, and a second try with
    the same --out was refused) or mid-run (the run directory keeps an interrupted summary):
    one line on stderr, exit status 130, no traceback."""
    import kite_sim.cli.fly as fly
    import kite_sim.rundir as rundir

    def interrupt(*_args, **_kwargs):
        raise KeyboardInterrupt

    if when == "before_the_run":
        monkeypatch.setattr(fly, "build_config", interrupt)
    elif when == "while_the_loop_is_built":
        monkeypatch.setattr(rundir, "ClosedLoop", interrupt)
    elif when == "while_the_config_is_written":  # the loop is built: its static topics are in the bag
        monkeypatch.setattr(rundir, "_write_yaml", interrupt)
    elif when == "while_the_plots_are_drawn":
        monkeypatch.setattr(rundir, "write_plots", interrupt)
    else:
        _interrupt_on_third_chunk(monkeypatch)
    out = tmp_path / "run"
    plots = [] if when == "while_the_plots_are_drawn" else ["--no-plots"]
    assert fly.main(["--transport", "inprocess", *plots, "--duration", "30", "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip()
    assert err.startswith("kite-fly: interrupted") and "\n" not in err and "Traceback" not in err
    if when in ("during_the_run", "while_the_plots_are_drawn"):
        # a flown run is kept (a review found one deleted when Ctrl-C came while its plots were drawn)
        status = json.loads((out / "summary.json").read_text())["status"]
        assert status == ("interrupted" if when == "during_the_run" else "completed")
        assert err == f"kite-fly: interrupted; {out} keeps what was flown (summary.json)"
        from kite_msgs_py.bag import is_complete

        assert is_complete(out / "bag")
    else:
        assert not out.exists()
    if when == "while_the_loop_is_built":
        assert err == f"kite-fly: interrupted; nothing was flown; {out} removed"
        # a directory the user made is left as it was: what the run added goes, the rest stays, and
        # an old summary there is not taken for this run's flight
        out.mkdir()
        (out / "config.yaml").write_text("mine\n")
        (out / "summary.json").write_text("{}\n")
        assert fly.main(["--transport", "inprocess", "--no-plots", "--duration", "30", "--out", str(out)]) == 130
        assert capsys.readouterr().err.strip() == f"kite-fly: interrupted; nothing was flown; {out} is as it was"
        assert sorted(p.name for p in out.iterdir()) == ["config.yaml", "summary.json"]
        assert (out / "config.yaml").read_text() == "mine\n" and (out / "summary.json").read_text() == "{}\n"
        # --out a/b/c with a missing: all of a goes (only c had; a review)
        deep = tmp_path / "a" / "b" / "c"
        assert fly.main(["--transport", "inprocess", "--no-plots", "--duration", "30", "--out", str(deep)]) == 130
        assert capsys.readouterr().err.strip() == f"kite-fly: interrupted; nothing was flown; {tmp_path / 'a'} removed"
        assert not (tmp_path / "a").exists()


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP"])
def test_cli_sigterm_in_process_stops_as_ctrl_c_does_with_status_143(tmp_path, capsys, monkeypatch, signame):
    """SIGTERM to an in-process kite-fly (a job scheduler's stop), or SIGHUP (its terminal
    closed): the run stops at once, the bag is closed and summary.json says interrupted by the
    signal; exit status 128 + the signal (143, 129); the process's own handler is back
    afterwards."""
    import signal

    import kite_sim.cli.fly as fly
    from kite_msgs_py.bag import is_complete

    sig = signal.Signals[signame]
    _signal_on_third_chunk(monkeypatch, sig)
    before = signal.signal(sig, signal.SIG_DFL)  # pytest's own, if any, is restored below
    try:
        out = tmp_path / "run"
        assert fly.main(["--transport", "inprocess", "--no-plots", "--duration", "30", "--out", str(out)]) == 128 + sig
        assert signal.getsignal(sig) is signal.SIG_DFL
    finally:
        signal.signal(sig, before)
    assert capsys.readouterr().err.strip().startswith("kite-fly: interrupted")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and signame in summary["status_reason"]
    assert is_complete(out / "bag") and summary["duration_s"] < 30.0


def test_cli_under_nohup_a_sighup_does_not_stop_the_run(tmp_path, monkeypatch):
    """nohup ignores SIGHUP so that a run outlives its terminal: kite-fly keeps it ignored."""
    import signal

    import kite_sim.cli.fly as fly

    calls = _signal_on_third_chunk(monkeypatch, signal.SIGHUP)
    before = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        out = tmp_path / "run"
        assert fly.main(["--transport", "inprocess", "--no-plots", "--duration", "30", "--out", str(out)]) == 0
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, before)
    assert json.loads((out / "summary.json").read_text())["status"] == "completed" and calls["n"] > 3


def test_sensor_noise_stream_is_no_other_runs_gust_stream():
    from kite_sim.runner import sensor_seed

    seeds = [sensor_seed(k) for k in range(100)]
    assert len(set(seeds)) == 100 and all(s >= 100 for s in seeds)  # never a small run seed
    noise = np.random.Generator(np.random.PCG64(sensor_seed(0))).standard_normal(1000)
    gusts = np.random.Generator(np.random.PCG64(1)).standard_normal(1000)  # run seed 1's gust stream
    assert not np.intersect1d(noise, gusts).size
    cfg = config(duration=1.0, seed=7).seeded()
    assert cfg.turbulence.seed == 7 and cfg.sensors.seed == sensor_seed(7)


def test_cli_compensate_latency_sets_the_dead_time_and_needs_the_adaptive_law(tmp_path, capsys):
    from kite_sim.cli.fly import build_config, main, make_parser

    args = make_parser().parse_args(["--latency", "0.12", "--actuation-latency", "0.03", "--compensate-latency"])
    cfg = build_config(args)
    assert cfg.make_controller().config.dead_time == pytest.approx(0.15, abs=1e-15)
    assert main(["--transport", "inprocess", "--controller", "pi", "--compensate-latency", "--no-plots",
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "kite-fly: --compensate-latency needs the adaptive law, not simulation.controller = 'pi'"


def test_cli_law_values_fly_the_thesis_and_the_printed_law_under_the_run_file(tmp_path, capsys):
    """--law-values thesis / printed give the controller exactly THESIS_VALUES / PRINTED_LAW_VALUES
    over the library's defaults (no tuned field left); a run file's controller field still
    holds over them; the PI law refuses the option in one line."""
    from kite_controller.adaptive import PRINTED_LAW_VALUES, THESIS_VALUES, AdaptiveControllerConfig
    from kite_sim.cli.fly import build_config, main, make_parser

    for name, values in (("thesis", THESIS_VALUES), ("printed", PRINTED_LAW_VALUES)):
        law = build_config(make_parser().parse_args(["--law-values", name])).make_controller().config
        assert law == AdaptiveControllerConfig(**values), name
    tuned = build_config(make_parser().parse_args(["--law-values", "tuned"])).make_controller().config
    assert tuned == build_config(make_parser().parse_args([])).make_controller().config
    run_file = tmp_path / "run.yaml"
    run_file.write_text("controller: {I: 0.5}\n")
    law = build_config(make_parser().parse_args(["--config", str(run_file), "--law-values", "printed"]))
    assert law.make_controller().config.I == 0.5 and law.make_controller().config.path_length_gain == 0.0
    pi_file = tmp_path / "pi.yaml"  # a PI run file flown adaptive with a profile: --controller first
    pi_file.write_text("simulation: {controller: pi}\n")
    law = build_config(make_parser().parse_args(["--config", str(pi_file), "--controller", "adaptive",
                                                 "--law-values", "thesis"])).make_controller().config
    assert law == AdaptiveControllerConfig(**THESIS_VALUES)
    assert main(["--transport", "inprocess", "--controller", "pi", "--law-values", "thesis", "--no-plots",
                 "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip() == "kite-fly: --law-values needs the adaptive law, not simulation.controller = 'pi'"


@pytest.mark.parametrize("law", ["adaptive", "pi"])
def test_cli_reference_direction_reverses_either_law_s_figure_eight(law):
    from kite_controller.reference import BESSEL_ZERO
    from kite_sim.cli.fly import build_config, make_parser

    plain = build_config(make_parser().parse_args(["--controller", law])).make_controller()
    ctrl = build_config(make_parser().parse_args(["--controller", law, "--reference-direction", "reversed"])).make_controller()
    assert not plain.reference.reverse and ctrl.reference.reverse
    assert ctrl.reference.theta0 == pytest.approx(BESSEL_ZERO + math.pi / 2, abs=1e-10)
    assert np.linalg.norm(ctrl.reference.gamma(0.3) - plain.reference.gamma(ctrl.reference.length - 0.3)) < 1e-9


def test_cli_reference_elevation_is_in_degrees_and_refused_in_degrees(tmp_path, capsys):
    from kite_sim.cli.fly import build_config, main, make_parser

    law = build_config(make_parser().parse_args(["--reference-elevation", "25"])).make_controller()
    assert law.config.reference_elevation == pytest.approx(math.radians(25.0), abs=1e-15)
    assert law.reference.elevation == pytest.approx(math.radians(25.0), abs=1e-15)
    assert main(["--transport", "inprocess", "--reference-elevation", "3", "--no-plots",
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("kite-fly: --reference-elevation = 3.0 is out of range: must be >= 5.72958 and < 74.4845 [deg] "
                   "(0.1 to 1.3 rad)")
    assert build_config(make_parser().parse_args(["--reference-elevation", "74.4845"])).make_controller()  # < 1.3 rad


def test_cli_refuses_realtime_in_process_in_one_line(tmp_path, capsys):
    """--realtime means something only on the ROS graph: in-process it is refused with exit
    status 2 and one line, and nothing is flown (no run directory)."""
    from kite_sim.cli.fly import main

    assert main(["--transport", "inprocess", "--realtime", "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip() == "kite-fly: --realtime needs --transport ros (it is inprocess)"
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv, line", [
    (["--transport", "ros", "--wall-clock"],
     "kite-fly: --wall-clock needs --realtime (a controller on the wall clock flies only a sim paced to it)"),
    (["--transport", "ros", "--realtime", "--wall-clock", "--controller", "none"],
     "kite-fly: --wall-clock needs a controller (it is none)"),
    (["--transport", "ros", "--realtime", "--wall-clock", "--latency", "0.4", "--latency-jitter", "0.09"],
     "kite-fly: --wall-clock with a sensor latency of 0.49 s (latency + jitter): kite-controller's stamp check drops "
     "parts older than its measurement_timeout (0.5 s), and sets this late (with 20 ms for the bridge's hops) would "
     "be; give controller.measurement_timeout more than that, or fly without --wall-clock"),
])
def test_cli_refuses_a_wall_clock_it_cannot_fly_in_one_line(tmp_path, capsys, argv, line):
    """--wall-clock puts kite-controller on the wall clock: without --realtime the sim would not
    keep to it, open loop there is no controller, and sets released after the controller's
    measurement_timeout would all be dropped by its stamp check; each is refused before anything
    flies."""
    from kite_sim.cli.fly import main

    assert main([*argv, "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip() == line
    assert not (tmp_path / "r").exists()


def _cli_loop(*opts: str) -> ClosedLoop:
    """The in-process loop kite-fly would fly with these options (not run yet)."""
    from kite_sim.cli.fly import build_config, make_parser

    return ClosedLoop(build_config(make_parser().parse_args(["--transport", "inprocess", *opts])))


def _cli_flown(*opts: str) -> ClosedLoop:
    cl = _cli_loop(*opts)
    cl.run()
    return cl


def test_a_measured_dead_time_flies_as_the_known_one():
    """--compensate-latency measured: the law is told only the actuation latency (0.05 s) and
    takes the measurement latency (0.13 s) from the sets' ages; in lockstep every age is 0.13 s,
    so D = 0.18 s from the first set and the commands are those of the law told D."""
    opts = ("--duration", "20", "--latency", "0.13", "--actuation-latency", "0.05", "--turbulence", "1.2", "--seed", "3")
    known = _cli_flown(*opts, "--compensate-latency")
    measured = _cli_flown(*opts, "--compensate-latency", "measured")
    assert measured.config.controller["dead_time"] == 0.05
    assert measured.controller.config.dead_time_source == "measured"
    assert known.controller.dead_time_ns == measured.controller.dead_time_ns == 180_000_000
    assert len(measured.record.steering) > 150 and measured.record.steering == known.record.steering


def test_with_jittered_latency_the_measured_dead_time_is_the_median_age_and_compensates():
    """0.1 s + U[0, 0.04 s] of measurement latency and 0.05 s of actuation: the law, told only the
    0.05 s, settles on D within DEAD_TIME_STEP of 0.05 s + the median age (≈ 0.12 s), and flies
    much closer than without compensation (measured 60 s, σ = 1.2, seed 3: J 0.0019 against 0.0046)."""
    from kite_controller.adaptive import DEAD_TIME_STEP_NS

    opts = ("--duration", "60", "--latency", "0.1", "--latency-jitter", "0.04", "--actuation-latency", "0.05",
            "--turbulence", "1.2", "--seed", "3")
    plain, measured = _cli_flown(*opts), _cli_flown(*opts, "--compensate-latency", "measured")
    ages = np.array(measured.record.release_ns) - np.array(measured.record.stamp_ns)
    assert ages.min() >= 100_000_000 and ages.max() <= 140_000_000 and len(set(ages.tolist())) > 100
    assert abs(measured.controller.dead_time_ns - (50_000_000 + np.median(ages))) < DEAD_TIME_STEP_NS
    assert measured.summary()["mean_tracking_error"] < 0.6 * plain.summary()["mean_tracking_error"]


def test_a_falling_measured_dead_time_keeps_the_commands_in_order():
    """A backlog at start-up: the first sets arrive 0.6 s old, then 0.13 s. D falls from 0.65
    to 0.18 s; a command sent after the fall must not act before one sent before it (the
    actuator keeps the order), so the commands in flight stay sorted by the instant they act."""
    cl = _cli_loop("--duration", "8", "--latency", "0.13", "--actuation-latency", "0.05", "--compensate-latency",
                   "measured")
    law = cl.controller
    observe, update, seen = law.observe_set_age, law.update, []

    def backlog(age_ns):
        observe(age_ns + (470_000_000 if len(seen) < 3 else 0))

    def checked(m):
        out = update(m)
        acts = [t for t, _ in law._in_flight]
        seen.append(law.dead_time_ns)
        assert acts == sorted(acts), (m.stamp_ns, acts)
        assert [t for t, _ in law._pending_flight] == sorted(t for t, _ in law._pending_flight)
        return out

    law.observe_set_age, law.update = backlog, checked
    cl.run()
    assert seen[:3] == [650_000_000] * 3 and seen[-1] == 180_000_000 and cl.summary()["status"] == "completed"
    assert all(abs(u) <= law.config.steering_limit for u in cl.record.steering)


def test_a_bare_compensate_latency_is_the_known_dead_time_whatever_the_config_file_chose(tmp_path):
    from kite_sim.cli.fly import build_config, make_parser

    cfg_file = tmp_path / "run.yaml"
    cfg_file.write_text("controller: {dead_time_source: measured, dead_time: 0.02}\n")
    law = build_config(make_parser().parse_args(["--config", str(cfg_file), "--latency", "0.13",
                                                 "--actuation-latency", "0.05", "--compensate-latency"])).make_controller()
    assert law.config.dead_time_source == "fixed" and law.dead_time_ns == 180_000_000


def test_the_measured_dead_time_is_the_median_age_and_ignores_clock_trouble():
    from kite_controller.adaptive import AGE_WINDOW, AdaptiveController, AdaptiveControllerConfig

    law = AdaptiveController(AdaptiveControllerConfig(dead_time=0.05, dead_time_source="measured"))
    assert law.dead_time_ns == 50_000_000  # nothing measured yet: the actuation part
    for age in (130, 130, 150, -5, 2500):  # ms; a negative or > 1 s age is not latency
        law.observe_set_age(age * 1_000_000)
    assert law.dead_time_ns == 50_000_000 + 130_000_000  # median of 130, 130, 150
    for _ in range(AGE_WINDOW):  # the window forgets: the latency grew to 200 ms
        law.observe_set_age(200_000_000)
    assert law.dead_time_ns == 250_000_000
    # jitter of ±3 ms moves the median by less than DEAD_TIME_STEP_NS: D stays, and so does
    # the estimator's queue (each change of D costs it an interval)
    law._pending_flight.append((0, None))
    for k in range(3 * AGE_WINDOW):
        law.observe_set_age(200_000_000 + ((k * 7919) % 7 - 3) * 1_000_000)
    assert law.dead_time_ns == 250_000_000 and len(law._pending_flight) == 1
    law.reset()
    assert law.dead_time_ns == 50_000_000
    fixed = AdaptiveController(AdaptiveControllerConfig(dead_time=0.05))
    fixed.observe_set_age(130_000_000)
    assert fixed.dead_time_ns == 50_000_000  # fixed: the ages are not used


def test_cli_refuses_a_controller_section_the_chosen_law_cannot_take_in_one_line(tmp_path, capsys):
    # --controller pi over a file's adaptive-only settings once ran into a traceback mid-start
    from kite_sim.cli.fly import main

    run = tmp_path / "run.yaml"
    run.write_text("controller: {dead_time: 0.1}\n")
    assert main(["--transport", "inprocess", "--config", str(run), "--controller", "pi", "--no-plots",
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kite-fly: controller: unknown key 'dead_time'")
    assert not (tmp_path / "r").exists()


def test_cycle_counter_settles_after_one_lap_and_ends_after_the_cycles():
    """L = 1, cycles = 1: the first finite s_c (0.2) is the origin; settling at the first
    answer 1 past it (stamp 3); done once the last answer is 2 past it. NaN answers (held
    outputs) neither settle nor end the run, and cycles = 0 never ends it."""
    from kite_sim.runner import CycleCounter

    counter, never = CycleCounter(1.0, 1.0), CycleCounter(0.0, 1.0)
    for stamp, s_c in enumerate([math.nan, 0.2, 1.1, 1.25, math.nan, 2.0, 2.2]):
        for c in (counter, never):
            c.observe(stamp, s_c)
        assert counter.settle_ns == (3 if stamp >= 3 else None)
        assert counter.done == (stamp == 6) and not never.done
    assert never.settle_ns == 3


def test_cli_warns_once_in_one_line_for_each_option_that_does_nothing():
    """Options that this run will not use are flown anyway, with one warning line each."""
    from kite_sim.cli.fly import build_config, make_parser, option_warnings

    def warned(*opts: str) -> list[str]:
        args = make_parser().parse_args(list(opts))
        return option_warnings(args, build_config(args))

    assert warned() == [] and warned("--winch", "pumping", "--reel-speed", "3", "--pumping-lengths", "300:400",
                                     "--reel-start", "30", "--duration", "60", "--power-in", "-0.25") == []
    assert warned("--compensate-latency") == [
        "--compensate-latency: the loop has no dead time (--latency and --actuation-latency are 0), so it changes "
        "nothing"]
    assert warned("--latency", "0.1", "--compensate-latency") == []
    assert warned("--reel-ramp", "5") == ["--reel-ramp: the reel speed is 0, so the winch stands still"]
    assert warned("--reel-start", "5") == ["--reel-start: the reel speed is 0, so the winch stands still (--reel-speed)"]
    assert warned("--correlation-rate", "2") == [
        "--correlation-rate: no turbulence in this run (--turbulence SIGMA, or a turbulence model in --config)"]
    assert warned("--correlation-rate", "2", "--turbulence", "1.2") == []
    assert warned("--winch", "tension", "--power-in", "-0.1", "--reel-in-speed", "1") == [
        "--reel-in-speed, --power-in: only the pumping winch uses them (--winch pumping; this run: tension)",
        "--winch tension with --reel-speed 0 never reels: --reel-speed is its largest reel-out speed"]
    assert warned("--reel-speed", "1", "--reel-start", "60") == [
        "--reel-start 60: the winch would start after the run ends (--duration 60)"]
    assert warned("--winch", "pumping", "--reel-speed", "3", "--pumping-lengths", "10:50") == [
        "the pumping band 10:50 m lies below the tether's start length 300 m: the first stroke reels in to 10 m"]
    # a review: a drum braking beyond a narrow band, a tether starting below it, --cycles
    assert warned("--winch", "pumping", "--reel-speed", "3", "--pumping-lengths", "300:310") == [
        "the winch's braking distance v²/(2a) = 2.25 m at 3 m/s and 2 m/s² is more than a tenth of the pumping "
        "band (10 m): the tether overshoots the band's ends by about that, and the cycle power suffers"]
    assert warned("--winch", "pumping", "--reel-speed", "3", "--pumping-lengths", "350:450", "--cycles", "2") == [
        "the tether's start length 300 m lies below the pumping band 350:450 m: the first stroke, from below the "
        "band, is no pumping cycle (it is not counted as one)",
        "--cycles 2 counts figure eights past settling, not pumping cycles: the run may end before a pumping cycle "
        "completes"]
    assert warned("--duration", "60", "--move-reference", "40:0:25", "--move-reference", "60:8:30,90:0:30") == [
        "reference move 90:0:30: due after the last set the run answers (t = 60 s: --duration 60 − latency 0), "
        "not flown"]
    assert warned("--duration", "20", "--latency", "0.5", "--move-reference", "19.8:5:30") == [
        "reference move 19.8:5:30: due after the last set the run answers (t = 19.5 s: --duration 20 − latency "
        "0.5), not flown"]
    assert warned("--latency-jitter", "0.1", "--compensate-latency") == [
        "--compensate-latency known compensates the nominal latency only, 0 here: the jitter is not compensated "
        "(--compensate-latency measured measures it)"]
    assert warned("--controller", "none", "--cycles", "1") == [
        "--cycles needs a controller (it counts the controller's figure eights): open loop, the run lasts --duration"]
    # open loop flies no reference; with a controller the kite starts on it, not at plant.initial (a QA pass)
    assert warned("--controller", "none", "--reference-elevation", "20", "--reference-direction", "reversed") == [
        "--reference-elevation, --reference-direction: open loop (--controller none) flies no reference"]
    assert warned("--controller", "none") == []


def test_cli_warns_that_a_run_files_initial_state_is_not_flown_with_a_controller(tmp_path):
    from kite_sim.cli.fly import build_config, make_parser, option_warnings

    f = tmp_path / "run.yaml"
    f.write_text("plant:\n  initial:\n    elevation: 0.3\n")
    from kite_sim.rundir import _write_yaml

    again = tmp_path / "config.yaml"  # a run's own config.yaml (every field, the initial state's defaults too)
    _write_yaml(again, ClosedLoop(SimulationConfig()).config.to_dict())
    for opts, expected in ((["--config", str(f)], ["plant.initial of --config is not flown: with a controller the "
                                                   "kite starts on the reference at simulation.initial_speed "
                                                   "(--controller none starts it at plant.initial)"]),
                           (["--config", str(f), "--controller", "none"], []), (["--config", str(again)], [])):
        args = make_parser().parse_args(opts)
        assert option_warnings(args, build_config(args)) == expected


def test_cli_help_states_the_ranges_the_validation_refuses_with():
    from kite_msgs_py.config import range_text
    from kite_sim.cli.fly import make_parser
    from kite_sim.sensors import SensorConfig

    help_of = {a.dest: " ".join(a.help.split()) for a in make_parser()._actions if a.help}
    assert range_text(SensorConfig, "latency") == ">= 0.0 and <= 10.0 [s]"
    assert f"measurement latency, {range_text(SensorConfig, 'latency')}" in help_of["latency"]
    assert ">= -20.0 and <= 20.0 [m/s]" in help_of["reel_speed"]
    assert ">= -0.5 and <= 0.5 [rad]" in help_of["power_in"]
    assert ">= 5.72958 and < 74.4845 [deg] (0.1 to 1.3 rad)" in help_of["reference_elevation"]  # as it refuses
    assert ">= 0.0 and < 1.0" in help_of["dropout"]


def test_cli_says_why_a_run_crashed_and_keeps_runs_latest_at_the_newest_run(tmp_path, monkeypatch, capsys):
    """The console summary names a crash's reason; a run given --out inside runs/ becomes
    runs/latest too; a run too short for J says so on stderr instead of printing None alone."""
    from kite_sim.cli.fly import main

    monkeypatch.chdir(tmp_path)
    # open loop on the single spring-damper from rest: it cannot lift the pod's weight and falls (~7 s)
    assert main(["--transport", "inprocess", "--controller", "none", "--tether", "spring_damper", "--duration", "15",
                 "--no-plots", "--out", "runs/fall"]) == 1
    out = capsys.readouterr().out
    assert "  status                 crashed\n  status_reason          kite reached the ground\n" in out
    assert (tmp_path / "runs" / "latest").resolve() == (tmp_path / "runs" / "fall").resolve()
    assert main(["--transport", "inprocess", "--duration", "2", "--no-plots", "--out", "runs/short"]) == 0
    captured = capsys.readouterr()
    assert "status_reason" not in captured.out
    assert captured.err.strip().splitlines() == [
        "kite-fly: note: J is undefined: the run ended before the first full figure eight was completed "
        "(settling, settle_s) or right at it, so J of (5.2) has no window; fly longer (--duration)"]
    assert (tmp_path / "runs" / "latest").resolve() == (tmp_path / "runs" / "short").resolve()
    assert main(["--transport", "inprocess", "--duration", "2", "--no-plots", "--out", str(tmp_path / "elsewhere")]) == 0
    assert (tmp_path / "runs" / "latest").resolve() == (tmp_path / "runs" / "short").resolve()  # not in runs/
    assert main(["--transport", "inprocess", "--duration", "2", "--no-plots", "--out", str(tmp_path / "runs" / "abs")]) == 0
    assert (tmp_path / "runs" / "latest").resolve() == (tmp_path / "runs" / "abs").resolve()  # in runs/, absolute
    capsys.readouterr()
    assert main(["--transport", "inprocess", "--duration", "2", "--no-plots", "--out", "runs/latest"]) == 2
    assert capsys.readouterr().err.strip() == ("kite-fly: --out runs/latest is the link to the newest run; choose "
                                               "another --out")
    assert os.readlink(tmp_path / "runs" / "latest") == "abs"


def test_seeds_beyond_int64_are_refused_in_one_line():
    """Seeds reach the ROS nodes as int64 parameters: a larger one would arrive as a double
    (another seed, other numbers than in-process), so it is refused, naming the range."""
    from kite_msgs_py.config import SEED_MAX, ConfigError

    assert config(seed=SEED_MAX).settings.seed == 2**63 - 1
    with pytest.raises(ConfigError, match=r"^simulation.seed = 9223372036854775808 is out of range: must be >= 0 "
                                          r"and <= 9223372036854775807$"):
        config(seed=SEED_MAX + 1)


@pytest.mark.parametrize("transport", ["inprocess", pytest.param("ros", marks=pytest.mark.ros)])
def test_a_hung_up_terminal_stops_the_run_as_sighup_and_keeps_the_summary(tmp_path, transport):
    """kite-fly in a terminal that goes away (the master side of its pty closed: the kernel
    sends SIGHUP, and every write to the terminal fails with EIO from then on): the run stops,
    the summary is written and the exit status is 129. Writing the progress bar or a last
    line to the dead terminal had ended it with a traceback, and on the ROS transport before
    the summary was written (a review)."""
    import fcntl
    import os
    import pty
    import select
    import struct
    import sys
    import termios
    import time

    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    flying = (out / "config.yaml") if transport == "inprocess" else (out / "ros" / "plant.log")
    pid, master = pty.fork()
    if pid == 0:  # the child: kite-fly on the pty, its controlling terminal, 80 columns (a bar is drawn)
        try:
            fcntl.ioctl(0, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
            os.execve(sys.executable, [sys.executable, "-m", "kite_sim.cli.fly", "--transport", transport,
                                       "--no-plots", "--duration", "3000", "--out", str(out)], env)
        finally:
            os._exit(127)
    seen, deadline = b"", time.monotonic() + 90.0
    try:  # until the run flies (in-process: config.yaml is written just before; ROS: the plant says so)
        while not (flying.exists() and (transport == "inprocess" or "starting the run" in flying.read_text())):
            assert time.monotonic() < deadline, seen[-500:]
            if select.select([master], [], [], 0.2)[0]:
                try:
                    seen += os.read(master, 4096)
                except OSError:
                    break
        time.sleep(1.0)
        if select.select([master], [], [], 0.5)[0]:
            os.read(master, 65536)  # the bar, drawn meanwhile
    finally:
        os.close(master)  # the terminal hangs up
    deadline = time.monotonic() + 60.0
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() > deadline:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            raise AssertionError("kite-fly did not stop on the hang-up")
        time.sleep(0.1)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 129, status
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and "SIGHUP" in summary["status_reason"]


@pytest.mark.parametrize("value", ["5", "[1, 2]", "abc", "0", "false", "[]"])
@pytest.mark.parametrize("section", ["simulation", "plant", "controller"])
def test_a_run_file_section_that_is_not_a_mapping_is_refused_in_one_line(tmp_path, section, value):
    """`simulation: 5` gave a TypeError traceback, `simulation: abc` a message naming no field,
    and `simulation: 0` flew the defaults without a word (a QA pass): each is one line now."""
    f = tmp_path / "run.yaml"
    f.write_text(f"{section}: {value}\n")
    with pytest.raises(ConfigError) as info:
        load_simulation_config(f)
    assert str(info.value).startswith(f"{section} = ") and str(info.value).endswith(
        f"is not allowed: must be a mapping of {section} settings")


def test_numbers_written_as_1e5_in_a_run_file_are_numbers(tmp_path):
    """YAML 1.1 (PyYAML) reads 1e5 as a string; the docs and ROS parameter files write numbers
    so: a run file takes them as numbers (`controller.Gamma = '1e5' has the wrong type` before)."""
    f = tmp_path / "run.yaml"
    f.write_text("simulation:\n  duration: 2e1\ncontroller:\n  Gamma: 1e5\nplant:\n  integrator:\n    rtol: 1e-4\n")
    cfg = load_simulation_config(f)
    assert cfg.settings.duration == 20.0 and cfg.controller["Gamma"] == 1e5 and cfg.plant.integrator.rtol == 1e-4
    f.write_text("simulation:\n  seed: 1e3\n")  # an integral number for an integer field, as 1000.0 is
    assert load_simulation_config(f).settings.seed == 1000


def test_a_run_file_reads_numbers_as_yaml_1_2_and_ros_parameter_files_do(tmp_path):
    """YAML 1.1 read `1:30` as the sexagesimal 90: a run file reads it as a ROS parameters file
    does, a string (refused in one line). `010` is the octal 8 to YAML 1.1 and rcl, 10 to YAML
    1.2: refused in one line naming where it is. Hex agrees everywhere."""
    f = tmp_path / "run.yaml"
    f.write_text("simulation:\n  seed: 10\n  duration: 0x1E\n")
    cfg = load_simulation_config(f)
    assert (cfg.settings.seed, cfg.settings.duration) == (10, 30.0)
    f.write_text("simulation:\n  duration: 1:30\n")
    with pytest.raises(ConfigError) as info:
        load_simulation_config(f)
    assert str(info.value).startswith("simulation.duration = '1:30' ") and "\n" not in str(info.value)
    f.write_text("simulation:\n  seed: 010\n")
    with pytest.raises(ConfigError) as info:
        load_simulation_config(f)
    assert str(info.value) == (f"config file {str(f)!r} is not valid YAML (line 2, column 9): '010' is ambiguous: "
                               "YAML 1.1 and ROS parameter files read it as the octal 8, YAML 1.2 as 10; write it "
                               "without the leading zero")


def test_a_failure_in_flight_is_an_error_in_one_line_not_an_interruption(tmp_path, monkeypatch, capsys):
    """In-process, an exception in the flight (a bug, a floating-point trap) was recorded as
    "interrupted" and ended in a traceback (a review; the ROS plant says "error"): its summary
    says error with the exception, kite-fly one line and exit 1, and the flight is kept."""
    from kite_sim.cli import fly

    def fail():
        raise FloatingPointError("simulated bug in a step")

    _on_third_chunk(monkeypatch, fail)
    out = tmp_path / "run"
    assert fly.main(["--transport", "inprocess", "--no-plots", "--duration", "30", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kite-fly: error: the flight failed: FloatingPointError: simulated bug "
                                               "in a step (at test_runner.py:")
    assert err[0].endswith(f"; {out} keeps what was flown (summary.json)")
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["status"], summary["status_reason"]) == ("error", "FloatingPointError: simulated bug in a step")


def test_a_run_directory_that_cannot_take_the_summary_is_one_line_in_process_too(tmp_path, capsys):
    """In-process an OSError writing the run directory was re-raised as a traceback (a review)."""
    from kite_sim.cli import fly

    out = tmp_path / "run"
    (out / "summary.json.tmp").mkdir(parents=True)  # in the way of the summary, as a full disk would be
    assert fly.main(["--transport", "inprocess", "--no-plots", "--duration", "2", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"kite-fly: error: cannot write the run directory {str(out)!r}: ")


def test_runs_started_in_one_second_get_directories_of_their_own(tmp_path, monkeypatch):
    """The default run directory was named by the second: two kite-fly started together shared
    one, the second's config over the first's (a review). A taken name gets -2, -3, ..."""
    from kite_sim.cli import fly

    monkeypatch.setattr(fly.time, "strftime", lambda fmt: "20261224-120000")
    runs = tmp_path / "runs"
    made = [fly._new_run_directory(runs) for _ in range(3)]
    assert [p.name for p in made] == ["20261224-120000", "20261224-120000-2", "20261224-120000-3"]
    assert all(p.is_dir() and not any(p.iterdir()) for p in made)


def test_an_interrupted_run_prints_its_summary_with_json(tmp_path, monkeypatch, capsys):
    """--json: an interrupted run printed nothing on stdout, though summary.json held it (a review)."""
    from kite_sim.cli import fly

    _interrupt_on_third_chunk(monkeypatch)
    out = tmp_path / "run"
    assert fly.main(["--transport", "inprocess", "--no-plots", "--json", "--duration", "30", "--out", str(out)]) == 130
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads((out / "summary.json").read_text()) and printed["status"] == "interrupted"


def test_a_bag_left_unclosed_is_said_on_stderr():
    """A recorder killed (or one whose disk stayed full) left the bag unindexed, and only
    bag_complete: false in the summary said so (a review)."""
    from kite_sim.cli.fly import result_notes

    cfg = config(duration=30.0)
    assert result_notes({"status": "error", "bag": "bag", "bag_complete": False}, cfg) == [
        "the bag was not closed (its recorder: ros/recorder.log): it reads as a killed writer's, up to its last "
        "chunk; kite_msgs_py.bag.recover('bag') makes it whole"]
    assert result_notes({"status": "error", "bag": "bag", "bag_complete": True}, cfg) == []


def test_a_plot_that_fails_does_not_fail_the_flight(tmp_path, monkeypatch, capsys):
    """A plotting error after a completed flight had been reported as "the flight failed"
    (exit 1) while summary.json said completed (a review): the run completes, the summary says
    what failed, and kite-fly notes it."""
    from kite_sim import rundir
    from kite_sim.cli import fly

    def broken(*args, **kwargs):
        raise RuntimeError("no display")

    monkeypatch.setattr(rundir, "write_plots", broken)
    out = tmp_path / "run"
    assert fly.main(["--transport", "inprocess", "--duration", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["plots_error"] == "RuntimeError: no display"
    assert any(line.startswith("kite-fly: note: the plots could not be drawn (RuntimeError: no display)")
               for line in capsys.readouterr().err.splitlines())


def test_a_run_file_refuses_a_key_given_twice_and_reads_00_as_zero(tmp_path):
    """YAML's last key had won silently, a whole section too (a review); 00 is 0 in every
    reading, so it is no ambiguous octal."""
    f = tmp_path / "run.yaml"
    f.write_text("simulation: {duration: 5}\nsimulation: {seed: 3}\n")
    with pytest.raises(ConfigError) as info:
        load_simulation_config(f)
    assert str(info.value) == (f"config file {str(f)!r} is not valid YAML (line 2, column 1): 'simulation' is given "
                               "twice (first at line 1): the second would replace the first")
    f.write_text("simulation:\n  duration: 5\n  duration: 500\n")
    with pytest.raises(ConfigError, match=r"\(line 3, column 3\): 'duration' is given twice \(first at line 2\)"):
        load_simulation_config(f)
    f.write_text("simulation:\n  seed: 00\n")
    assert load_simulation_config(f).settings.seed == 0


@pytest.mark.parametrize("data, message", [
    ({"sensors": {"rate": 1.0}}, "controller.measurement_timeout = 0.5 is out of range for sensors.rate = 1.0: must "
                                 "be > the sensors' period 1 [s] (every set would come stale)"),
    ({"turbulence": {"sigma_lateral": 2.0}}, "turbulence.sigma_lateral = 2.0 does nothing with turbulence.model = "
                                             "'none': set turbulence.model (simplified_dryden or dryden), or the sigma "
                                             "to 0"),
    ({"plant": {"integrator": {"initial_step": 10.0}}}, "plant.integrator.initial_step = 10.0 is out of range: must "
                                                        "be <= plant.integrator.max_step = 0.05 [s]"),
    ({"plant": {"tether": {"model": False}}}, "plant.tether.model = False has the wrong type: expected a string (one "
                                              "of 'chain', 'spring_damper', 'constraint') (a YAML word such as yes, "
                                              "no, on or off is read as true or false unless quoted)"),
])
def test_settings_that_would_fly_nonsense_are_refused_in_one_line(data, message):
    """Accepted before (a review): 1-Hz sensors flew a whole run stale and "completed", a
    sigma under the default model none flew calm, a first integrator step above the largest."""
    with pytest.raises(ConfigError) as info:
        SimulationConfig.from_dict(data)
    assert str(info.value) == message


def test_numpy_numbers_are_numbers():
    import numpy as np

    assert RunSettings(seed=np.int64(3)).seed == 3 and type(RunSettings(seed=np.int64(3)).seed) is int
    assert RunSettings(duration=np.float32(2.5)).duration == 2.5


def test_a_config_that_sets_nothing_or_an_unflown_controller_section_is_warned_of(tmp_path, capsys):
    """An empty --config flew the defaults, and a controller section under controller: none
    (a typo in it too) flew without a word (a review)."""
    from kite_sim.cli import fly

    empty, unflown = tmp_path / "empty.yaml", tmp_path / "none.yaml"
    empty.write_text("# nothing yet\n")
    unflown.write_text("simulation: {controller: none}\ncontroller: {stering_limit: 0.01}\n")
    for f, line in ((empty, f"kite-fly: warning: --config {empty}: the file sets nothing (empty, or comments only): "
                            "the defaults fly"),
                    (unflown, "kite-fly: warning: --config's controller section (stering_limit) is not flown with no "
                              "controller (simulation.controller: none), nor checked")):
        assert fly.main(["--transport", "inprocess", "--config", str(f), "--duration", "1", "--no-plots",
                         "--out", str(tmp_path / f.stem)]) == 0
        assert line in capsys.readouterr().err.splitlines()


def test_the_python_api_refuses_a_section_of_the_wrong_kind_in_one_line():
    """From Python a nested section of the wrong kind was taken (PlantConfig().replace(kite=5)),
    or failed later as an AttributeError or TypeError (a review); a mapping is taken as the
    section it is in a run file."""
    from kite_sim.config import KiteConfig, PlantConfig, TetherConfig

    assert PlantConfig(kite={"mass": 1.0}).kite.mass == 1.0
    assert SimulationConfig().replace(settings={"duration": 7.0}).settings.duration == 7.0
    for make, message in (
            (lambda: PlantConfig().replace(kite=5), "plant.kite = 5 is not allowed: must be a mapping of plant.kite settings"),
            (lambda: PlantConfig().replace(kite=TetherConfig()), "plant.kite = TetherConfig("),
            (lambda: KiteConfig().replace(masss=1), "plant.kite: unknown key 'masss'; allowed keys are mass, "),
            (lambda: SimulationConfig().replace(settings=5), "simulation = 5 is not allowed: must be a mapping of "
                                                              "simulation settings"),
            (lambda: SimulationConfig().replace(controller=None), "controller = None is not allowed: "),
            (lambda: SimulationConfig.from_dict([1, 2]), "config = [1, 2] is not allowed: must be a mapping of sections")):
        with pytest.raises(ConfigError) as info:
            make()
        assert str(info.value).startswith(message) and "\n" not in str(info.value)


@pytest.mark.parametrize("argv, message", [
    (["--compensate-latency", "--latency", "0.6", "--actuation-latency", "0.6"],
     "kite-fly: controller.dead_time = 1.2 is out of range: must be >= 0.0 and <= 1.0 [s] (with --compensate-latency "
     "known: --latency + --actuation-latency)"),
    (["--turbulence", "-1"], "kite-fly: turbulence.sigma_longitudinal = -1.0 is out of range: must be >= 0.0 and <= "
                             "30.0 [m/s] (from --turbulence)"),
])
def test_an_option_s_refusal_names_the_option_given(tmp_path, capsys, argv, message):
    """A refusal named the fields the options set, which the user never typed (a review)."""
    from kite_sim.cli import fly

    assert fly.main(["--transport", "inprocess", *argv, "--duration", "1", "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [message]


def _without_sets_between(monkeypatch, start_s: float, end_s: float) -> None:
    """The sensors release no set stamped in [start_s, end_s): a gap in the measurements."""
    from kite_sim import sensors

    release = sensors.SensorSuite.release

    def gapped(self, now_ns):
        return [m for m in release(self, now_ns) if not start_s <= m.stamp_ns * 1e-9 < end_s]

    monkeypatch.setattr(sensors.SensorSuite, "release", gapped)


def test_a_gap_across_a_lap_s_end_keeps_the_corrected_path_length_cumulative(monkeypatch):
    """Re-acquiring after a gap took the lap of the old s_c (floor): a gap across a lap's end
    moved s_c back by almost a lap, so the run settled a lap late (22.1 -> 44.4 s) and counted
    a lap less (a review). The lap is the one from a quarter behind to three quarters ahead."""
    plain = ClosedLoop(config(duration=60.0)).run().summary()
    _without_sets_between(monkeypatch, 21.5, 23.0)
    loop = ClosedLoop(config(duration=60.0)).run()
    gapped = loop.summary()
    s_c = np.array([t["corrected_path_length"] for t in loop.record.tracking])
    assert np.min(np.diff(s_c)) > -0.05  # no step back by a lap
    assert gapped["settle_s"] == pytest.approx(23.0) and plain["settle_s"] == pytest.approx(22.1)
    assert gapped["cycles"] == pytest.approx(plain["cycles"], abs=0.01)


def test_the_cross_track_error_after_a_move_at_once_is_the_distance_to_the_moved_curve():
    """The projection carried the old curve's table index onto the moved one and followed the
    wrong lobe: 0.0301 against the true 0.0051 (a review). Checked against a brute-force
    distance to 20 000 points of each configured curve (which near the lobes' crossing may be
    to the lobe not flown, so a few samples differ by design)."""
    from kite_sim.analysis import cross_track_by_segment

    cfg = SimulationConfig.from_dict({"simulation": {"duration": 60.0},
                                      "controller": {"reference_moves": "10:10:35", "reference_slew_rate": 0.0}})
    loop = ClosedLoop(cfg).run()
    t = np.array(loop.record.stamp_ns) * 1e-9
    gamma = np.array(loop.record.gamma)
    curves = loop._configured_curves()
    got = cross_track_by_segment(t, gamma, curves)
    bounds = [start for start, _ in curves[1:]] + [np.inf]
    for (start, curve), end in zip(curves, bounds):
        points = curve.sample(20000)
        part = (t >= start) & (t < end)
        brute = np.array([np.min(np.linalg.norm(points - g, axis=1)) for g in gamma[part]])
        assert np.mean(np.abs(got[part] - brute) < 1e-3) > 0.98
        assert abs(np.mean(got[part]) - np.mean(brute)) < 1e-4


def test_a_run_directory_says_how_it_was_flown_and_a_run_file_from_it_says_what_it_does_not_bring(tmp_path, capsys):
    """A review: summary.json and config.yaml held neither the command line nor kitetrack's
    version, and re-flying a --realtime --wall-clock --ins run from its config.yaml flew an
    ordinary lockstep run, unsaid. provenance.json holds the command (re-runnable as it
    stands), the options config.yaml does not, and the code (the digest of its source, as the
    sweeps key rows by it); a --config from such a run directory flown otherwise says so."""
    import json
    import shlex

    from kite_sim.cli.fly import FLOWN_WITH, main
    from kite_sim.sweep import code_version

    first = tmp_path / "first"
    argv = ["--transport", "inprocess", "--no-plots", "--duration", "2", "--seed", "4", "--out", str(first)]
    assert main(argv) == 0
    record = json.loads((first / "provenance.json").read_text())
    assert record["argv"] == ["kite-fly", *argv] and shlex.split(record["command"]) == record["argv"]
    assert record["flown_with"] == {"transport": "inprocess", "realtime": False, "wall_clock": False, "ins": False,
                                    "viz": False}
    assert tuple(record["flown_with"]) == FLOWN_WITH
    assert record["code_version"] == code_version()
    assert set(record) >= {"kitetrack_version", "git_commit", "git_tracked_changes", "python", "started_utc"}
    capsys.readouterr()
    # the same options: nothing to say
    assert main(["--transport", "inprocess", "--no-plots", "--config", str(first / "config.yaml"), "--out",
                 str(tmp_path / "again")]) == 0
    assert "a run file holds the configuration" not in capsys.readouterr().err
    # a run flown with --viz (the provenance rewritten so, to keep the test free of ROS)
    record["flown_with"]["viz"] = True
    (first / "provenance.json").write_text(json.dumps(record))
    assert main(["--transport", "inprocess", "--no-plots", "--config", str(first / "config.yaml"), "--out",
                 str(tmp_path / "other")]) == 0
    err = capsys.readouterr().err
    assert (f"kite-fly: note: {first / 'config.yaml'} is the config of a run flown with viz True (its provenance.json: "
            f"{record['command']}); this run is flown with viz False: a run file holds the configuration, not how it "
            "was flown") in err
