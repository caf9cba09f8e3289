"""The pumping winch (simulation.winch: pumping, thesis §6.2's third open problem) and the
winch's energy bookkeeping (kite_sim.analysis.winch_summary)."""

from __future__ import annotations

import numpy as np
import pytest

from kite_msgs_py import topics
from kite_msgs_py.config import ConfigError
from kite_sim.analysis import winch_summary
from kite_sim.runner import ClosedLoop, RunSettings, SimulationConfig, Winch
from kite_sim.sensors import SensorConfig, SensorSuite

S = 1_000_000_000  # ns
PUMPING = {"winch": "pumping", "reel_start": 1.0, "reel_speed": 3.0, "pumping_length_low": 300.0,
           "pumping_length_high": 301.0, "pumping_reel_in_speed": 2.0, "pumping_power_in": -0.2,
           "pumping_power_rate": 0.1}


def test_pumping_winch_law_on_scripted_samples():
    """At 10 Hz: the power setting moves by 0.1 rad/s / 10 = 0.01 rad per sample, the speed by
    2 m/s² / 10 = 0.2 m/s. Reel-out is the tension law (2000..3000 N, ceiling 3 m/s) at the power
    flown before reel_start; from ℓ ≥ 301 m it depowers to -0.2 rad and reels in at 2 m/s times
    the share of the depowering done; from ℓ ≤ 300 m it powers up again and reels out."""
    winch = Winch(RunSettings(**PUMPING), SensorSuite(SensorConfig()))
    assert winch.uses_force and not winch.immediate and winch.event_ns == S
    assert winch.pumping_after_sample(S - 1, 3.0, 5000.0, 300.0, 0.01) == (0.0, 0.01)
    assert winch.phase is None and winch.power_setting(0.03) == 0.03  # the operator's, before the cycle runs
    t = S
    speed, power = winch.pumping_after_sample(t, 3.0, 5000.0, 300.0, 0.01)
    assert (speed, power) == (pytest.approx(0.2, abs=1e-12), 0.01) and winch.phase == "out"
    assert winch.power_setting(0.03) == 0.01  # the cycle's from now on
    for force in (5000.0, 5000.0, 2500.0):
        t += S // 10
        speed, power = winch.pumping_after_sample(t, 3.0, force, 300.5, power)
    assert speed == pytest.approx(0.8, abs=1e-12) and power == 0.01  # 0.4, 0.6, then 0.8 towards 1.5
    t += S // 10
    speed, power = winch.pumping_after_sample(t, 3.0, 5000.0, 301.0, power)
    assert winch.phase == "in" and winch.reel_ins == 1
    assert power == pytest.approx(0.0, abs=1e-15) and speed == pytest.approx(0.6, abs=1e-12)
    powers, speeds = [power], [speed]
    for _ in range(30):
        t += S // 10
        speed, power = winch.pumping_after_sample(t, 3.0, 9000.0, 300.9, power)  # the force does not matter now
        powers.append(power)
        speeds.append(speed)
    assert np.diff(powers[:21]) == pytest.approx([-0.01] * 20, abs=1e-12) and powers[21:] == [-0.2] * 10
    prev = 0.8
    for p, v in zip(powers, speeds):
        want = -2.0 * (0.01 - p) / 0.21
        assert v == pytest.approx(prev + max(-0.2, min(0.2, want - prev)), abs=1e-12)
        prev = v
    assert speeds[-1] == -2.0
    t += S // 10
    speed, power = winch.pumping_after_sample(t, 3.0, 500.0, 300.0, power)
    assert winch.phase == "out" and winch.reel_ins == 1
    assert power == pytest.approx(-0.19, abs=1e-12) and speed == pytest.approx(-1.8, abs=1e-12)  # towards 0 (no pull)


def test_pumping_settings_are_checked_in_one_line():
    with pytest.raises(ConfigError, match="pumping_length_high = 300.0 is out of range: must be > pumping_length_low"):
        RunSettings.from_dict({**PUMPING, "pumping_length_high": 300.0})
    with pytest.raises(ConfigError, match="reel_speed = 0.0 is out of range for simulation.winch = 'pumping'"):
        RunSettings.from_dict({**PUMPING, "reel_speed": 0.0})
    with pytest.raises(ConfigError, match="reel_ramp .* must be 0"):
        RunSettings.from_dict({**PUMPING, "reel_ramp": 2.0})
    with pytest.raises(ConfigError, match="pumping_power_in = -0.6 is out of range"):
        RunSettings.from_dict({**PUMPING, "pumping_power_in": -0.6})
    # reeling in powered would multiply the line force: refused where the reel-out power is known
    with pytest.raises(ConfigError, match=r"pumping_power_in = 0.01 is out of range: must be < "
                                          r"plant.kite.power_setting = 0.01"):
        SimulationConfig.from_dict({"simulation": {**PUMPING, "pumping_power_in": 0.01}})
    with pytest.raises(ConfigError, match="must be < plant.kite.power_setting = -0.3"):
        Winch(RunSettings(**PUMPING), SensorSuite(SensorConfig()), power_setting=-0.3)


def test_winch_summary_is_the_work_of_the_speeds_flown():
    """1 kN; 0.1 s samples; from 300 m: reel-out at 1 m/s for 1 s, reel-in at 2 m/s for 0.5 s,
    twice, then out again: 1000 J per second out, 1000 J per 0.5 s in (the last sample's speed
    is not flown: 2.4 s out in all). Cycles start at a reel-out after a reel-in, and at the
    run's first only if it starts from the band's low end: 1 complete cycle, or 2 counting
    the first stroke from 300 m; a first stroke begun inside the band is not a whole one."""
    t = np.arange(40) * 0.1
    v = np.array([0.0] * 5 + [1.0] * 10 + [-2.0] * 5 + [1.0] * 10 + [-2.0] * 5 + [1.0] * 5)
    length = 300.0 + np.concatenate(([0.0], np.cumsum(v[:-1] * 0.1)))
    f = np.full(t.size, 1000.0)
    s = winch_summary(t, f, v)
    assert s["winch_energy_out_J"] == pytest.approx(2400.0, rel=1e-12)
    assert s["winch_energy_in_J"] == pytest.approx(2000.0, rel=1e-12)
    assert s["pumping_cycles"] == 1 and s["pumping_mean_power_W"] == pytest.approx(0.0, abs=1e-9)
    both = winch_summary(t, f, v, length, 300.0)
    assert both["pumping_cycles"] == 2 and both["pumping_mean_power_W"] == pytest.approx(0.0, abs=1e-9)
    assert winch_summary(t, f, v, length, 299.0)["pumping_cycles"] == 1  # the first stroke began above the band
    f[5:15] = 3000.0  # the first reel-out pulls three times as hard: 2000 J more over the 3 s of two cycles
    assert winch_summary(t, f, v, length, 300.0)["pumping_mean_power_W"] == pytest.approx(2000.0 / 3.0, rel=1e-12)
    assert winch_summary(t[:1], f[:1], v[:1])["pumping_cycles"] == 0


def test_pumping_cycles_keep_the_kite_tracking_and_their_energy_is_the_bags():
    """Calm air, pumping from 30 s between 300 and 310 m: the power setting flown never moves
    faster than 0.1 rad/s, reel-in starts at ≥ 310 m and reel-out at ≤ 300 m, the summary's
    energies are those of sim/truth as recorded, the cycle makes net energy, and the kite keeps
    tracking (J 0.012 in the measured run; a constant 2 m/s reel-out loses it, J 0.28)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from kite_msgs_py.conversions import scalars_from_msg

    log = []
    cfg = SimulationConfig.from_dict({"simulation": {**PUMPING, "duration": 90.0, "reel_start": 30.0,
                                                     "pumping_length_high": 310.0}})
    loop = ClosedLoop(cfg, recorder=lambda topic, data, t: log.append(data) if topic == topics.SIM_TRUTH else None)
    loop.run()
    summary = loop.summary()
    assert summary["status"] == "completed"
    truth = [scalars_from_msg(deserialize_message(d, JointState)) for d in log]
    stamps = np.array([s for s, _ in truth], dtype=float) * 1e-9
    values = {name: np.array([v[name] for _, v in truth]) for name in topics.SIM_TRUTH_NAMES}
    power, speed, length = values["power_setting"], values["reel_speed"], values["tether_length"]
    assert np.max(np.abs(np.diff(power))) <= 0.01 + 1e-12
    assert power.min() == pytest.approx(-0.2, abs=1e-12) and power.max() == pytest.approx(0.01, abs=1e-12)
    reeling_in = speed < 0.0
    first_in = np.flatnonzero(reeling_in[1:] & ~reeling_in[:-1]) + 1
    # the first sample reeling out after each reel-in (the winch may stand still in between)
    last_in = np.maximum.accumulate(np.where(reeling_in, np.arange(speed.size), -1))
    out = speed > 0.0
    first_out = np.flatnonzero(out[1:] & (last_in[:-1] > np.maximum.accumulate(np.where(out, np.arange(speed.size),
                                                                                         -1))[:-1])) + 1
    assert first_in.size >= 2 and first_out.size >= 2
    assert np.all(length[first_in - 1] >= 310.0 - 3.0)  # the winch had to stop first: ≤ v²/2a + vΔt of run-on
    assert np.all(power[first_in] < 0.01) and np.all(length[last_in[first_out]] <= 300.0 + 1e-9)
    again = winch_summary(stamps, values["ground_force"], speed, length, 300.0)  # the first stroke from 300 m counts
    for key in ("winch_energy_out_J", "winch_energy_in_J", "pumping_cycles", "pumping_mean_power_W"):
        assert summary[key] == again[key]
    assert summary["pumping_cycles"] == first_out.size
    assert summary["pumping_mean_power_W"] > 100.0
    assert summary["mean_tracking_error"] < 0.02


def test_kite_analyze_gives_the_run_s_pumping_figures_from_its_bag(tmp_path):
    """The bag alone (its sim/truth and the run's config) gives the figures the run
    reported, and kite-analyze's table shows them; the recoveries of a reel-in below 18 m/s
    are counted from sim/truth's winch_recovering, as many as the winch began, with or
    without the run's config."""
    import shutil

    from kite_sim.cli.analyze import _table, analyze
    from kite_sim.rundir import run_to_directory

    cfg = SimulationConfig.from_dict({"simulation": {**PUMPING, "duration": 10.0, "pumping_min_airspeed": 18.0}})
    summary = run_to_directory(cfg, tmp_path / "run", plots=False)
    loop = summary.pop("_loop")
    again = analyze(tmp_path / "run")
    assert summary["pumping_cycles"] >= 1
    assert summary["pumping_reel_in_recoveries"] == loop.winch.recoveries >= 1
    for key in ("winch_energy_out_J", "winch_energy_in_J", "pumping_cycles", "pumping_mean_power_W",
                "pumping_reel_in_recoveries"):
        assert again[key] == summary[key], key
    assert f"pumping cycles                   {summary['pumping_cycles']}" in _table(again)
    assert f"reel-in airspeed recoveries      {loop.winch.recoveries}" in _table(again)
    shutil.copytree(tmp_path / "run" / "bag", tmp_path / "bare")
    assert analyze(tmp_path / "bare")["pumping_reel_in_recoveries"] == loop.winch.recoveries


def test_recoveries_are_the_rises_of_the_recorded_flag():
    """recovery_count: rises of winch_recovering, a first sample set counting; None for an
    empty record or one recorded before the flag existed (NaN); a run that recovered at no
    sample, summarised without its config, reports no count."""
    from kite_sim.analysis import recovery_count
    from kite_sim.runner import RunRecord, reeling_summary

    assert recovery_count([0, 1, 1, 0, 0, 1, 0, 1]) == 3
    assert recovery_count([1, 1, 0]) == 1 and recovery_count([0.0, 0.0]) == 0
    assert recovery_count([]) is None and recovery_count([0.0, float("nan")]) is None
    rec = RunRecord()
    for k, speed in enumerate((0.0, 1.0, -1.0)):
        rec.add_truth(0.1 * k, {"tether_length": 300.0, "ground_force": 1e3, "reel_speed": speed, "winch_recovering": 0.0})
    assert "pumping_reel_in_recoveries" not in reeling_summary(rec)
    assert reeling_summary(rec, RunSettings(**PUMPING))["pumping_reel_in_recoveries"] == 0
    rec.truth_recovering[-1] = 1.0
    assert reeling_summary(rec)["pumping_reel_in_recoveries"] == 1


def test_a_reel_out_power_not_above_the_reel_in_one_is_kept_for_reel_in():
    """An operator's reel-out power setting (ROS: not checked by the config) at or below
    pumping_power_in: the cycle notes it cannot depower and reels in at that power, at the
    full reel-in speed, rather than power the kite up to reel in. A slow kite then has no
    depowering to recover from: no recovery is counted."""
    winch = Winch(RunSettings(**PUMPING, pumping_min_airspeed=10.0), SensorSuite(SensorConfig()), power_setting=0.01)
    t = S
    speed, power = winch.pumping_after_sample(t, 3.0, 5000.0, 300.0, -0.3)
    assert winch.cannot_depower and winch.power_out == -0.3
    speeds = []
    for _ in range(15):
        t += S // 10
        speed, power = winch.pumping_after_sample(t, 3.0, 5000.0, 301.5, power, airspeed=5.0)
        assert power == -0.3
        speeds.append(speed)
    assert winch.phase == "in" and speeds[-1] == -2.0  # accelerating at 0.2 m/s per sample to the full speed
    assert winch.recoveries == 0 and not winch.recovering


def test_a_reel_in_powers_the_kite_up_while_its_airspeed_is_below_the_minimum():
    """pumping_min_airspeed 10 m/s, margin 2 m/s: a reel-in sample below 10 m/s begins a
    recovery (one count): the power setting moves back up at 0.01 rad per sample while the
    drum reels in on at the full 2 m/s, through 11.9 m/s; at 12 m/s it depowers again and
    reels in at 2 m/s × the share of the depowering done (within 0.2 m/s per sample). Reel-out
    ignores the airspeed, and a recovery ends at the change of phase."""
    winch = Winch(RunSettings(**PUMPING, pumping_min_airspeed=10.0), SensorSuite(SensorConfig()))
    t = S
    speed, power = winch.pumping_after_sample(t, 3.0, 2000.0, 300.5, 0.01, airspeed=5.0)
    assert winch.phase == "out" and not winch.recovering and winch.recoveries == 0 and (speed, power) == (0.0, 0.01)
    t += S // 10
    speed, power = winch.pumping_after_sample(t, 3.0, 2000.0, 301.0, power, airspeed=20.0)
    for _ in range(30):  # fully depowered, reeling in at 2 m/s
        t += S // 10
        speed, power = winch.pumping_after_sample(t, 3.0, 500.0, 300.9, power, airspeed=20.0)
    assert (speed, power) == (-2.0, -0.2) and winch.recoveries == 0
    speeds, powers = [], []
    for airspeed in (9.9, 11.0, 11.9, 10.0, 11.9):
        t += S // 10
        speed, power = winch.pumping_after_sample(t, 3.0, 500.0, 300.9, power, airspeed=airspeed)
        speeds.append(speed)
        powers.append(power)
        assert winch.recovering and winch.recoveries == 1
    assert speeds == [-2.0] * 5
    assert powers == pytest.approx([-0.19, -0.18, -0.17, -0.16, -0.15], abs=1e-12)
    t += S // 10
    speed, power = winch.pumping_after_sample(t, 3.0, 500.0, 300.9, power, airspeed=12.0)
    assert not winch.recovering and power == pytest.approx(-0.16, abs=1e-12)
    # it wants -2 × (0.01 + 0.16)/0.21 = -1.62 m/s and gets there within 0.2 m/s per sample
    assert speed == pytest.approx(-1.8, abs=1e-12)
    t += S // 10
    winch.pumping_after_sample(t, 3.0, 500.0, 300.9, power, airspeed=9.0)
    assert winch.recovering and winch.recoveries == 2
    t += S // 10
    winch.pumping_after_sample(t, 3.0, 500.0, 300.0, power, airspeed=9.0)
    assert winch.phase == "out" and not winch.recovering and winch.recoveries == 2


def test_the_airspeed_recovery_is_off_by_default_and_a_run_counts_its_recoveries():
    """With the default pumping_min_airspeed 0 no airspeed starts a recovery; with the minimum
    above every airspeed flown a run recovers from its first reel-in sample on, so the kite
    is never depowered (the power setting stays the reel-out one) while the drum reels in."""
    assert RunSettings().pumping_min_airspeed == 0.0
    winch = Winch(RunSettings(**PUMPING), SensorSuite(SensorConfig()))
    winch.pumping_after_sample(S, 3.0, 2000.0, 301.0, 0.01, airspeed=0.0)
    assert winch.phase == "in" and not winch.recovering
    d = {"simulation": {**PUMPING, "duration": 8.0, "pumping_min_airspeed": 100.0, "pumping_airspeed_margin": 0.0},
         "plant": {"tether": {"length": 300.5}}}
    cl = ClosedLoop(SimulationConfig.from_dict(d))
    powers, k = [], 0
    while cl.running:
        k += 1
        cl.advance_to(k * S // 10)
        powers.append(cl.plant.power_setting)
    s = cl.summary()
    assert s["status"] == "completed" and s["pumping_reel_in_recoveries"] == cl.winch.reel_ins >= 1
    assert set(powers) == {0.01} and min(cl.record.truth_reel_speed) < -1.5  # reeling in, towards 2 m/s


def test_a_first_stroke_from_below_the_band_is_no_cycle():
    """A review: a tether started below pumping_length_low had its longer first stroke (250 ->
    400 -> 300 m) counted as a whole cycle (794 W against 641 W from 300 m)."""
    from kite_sim.analysis import pumping_cycle_starts

    v = [1.0, 1.0, -1.0, -1.0, 1.0, 1.0, -1.0, 1.0]
    at_low = [300.0, 350.0, 400.0, 350.0, 300.0, 350.0, 400.0, 300.0]
    below = [250.0] + at_low[1:]
    assert pumping_cycle_starts(v, at_low, 300.0) == [0, 4, 7]
    assert pumping_cycle_starts(v, below, 300.0) == [4, 7]
