"""kite-identify: the side-force control derivative and the actuation delay from flight data (thesis §5.4)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import yaml

from kite_controller.adaptive import AdaptiveControllerConfig
from kite_controller.identification import FlightData, IdentificationConfig, identify_side_force
from kite_msgs_py.config import ConfigError
from kite_msgs_py.frames import quaternion_from_matrix
from kite_sim.aero import lift_curve
from kite_sim.cli.identify import main
from kite_sim.plant import KitePlant
from kite_sim.rundir import run_to_directory
from kite_sim.runner import RunSettings, SimulationConfig
from kite_sim.sensors import SensorConfig
from kite_sim.turbulence import TurbulenceConfig


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _synthetic(delay: float, cy: float, cy0: float, mass: float, n: int = 2000, seed: int = 4,
               commands: int | None = None, hold_from: int | None = None) -> FlightData:
    """Samples at 10 Hz whose side force is exactly (1) with the command in effect ``delay`` after
    it was sent (integer nanoseconds, as the plant's instants), and kilonewtons along body x and z
    (a tether's pull) that must not leak in; ``commands``: only the first ones are sent (the
    controller handed the kite back), the kite steered on; ``hold_from``: the steering at the
    limit from that sample on."""
    rng = np.random.default_rng(seed)
    stamps = 100_000_000 * np.arange(n, dtype=np.int64)
    sent = stamps.copy()  # answered at once, as in the lockstep simulation
    u = np.clip(np.cumsum(rng.normal(0.0, 0.004, n)), -0.015, 0.015)
    if hold_from is not None:
        u[hold_from:] = 0.015
    air = rng.normal(size=(n, 3))
    air *= (rng.uniform(10.0, 30.0, n) / np.linalg.norm(air, axis=1))[:, None]
    acc, att = np.empty((n, 3)), np.empty((n, 4))
    for k in range(n):
        R = _random_rotation(rng)
        att[k] = quaternion_from_matrix(R)
        j = np.searchsorted(sent + round(delay * 1e9), stamps[k], side="left") - 1
        applied = u[j] if j >= 0 else 0.0
        qs = 0.5 * 1.225 * float(air[k] @ air[k]) * 11.0
        body = np.array([rng.uniform(-3e3, 3e3), qs * (cy0 + cy * applied), rng.uniform(-3e3, 3e3)]) / mass
        acc[k] = R @ body + np.array([0.0, 0.0, -9.81])
    m = n if commands is None else commands
    return FlightData(stamps, acc, air, att, sent[:m], u[:m])


def _with(data: FlightData, **changes) -> FlightData:
    return dataclasses.replace(data, **changes)


def test_an_exact_side_force_is_recovered_with_its_delay_and_the_tether_s_pull_does_not_leak_in():
    data = _synthetic(delay=0.23, cy=7.5, cy0=0.004, mass=20.0)
    fit = identify_side_force(data, IdentificationConfig(kite_mass=20.0))
    assert fit.cy == pytest.approx(7.5, rel=1e-9)
    assert fit.cy0 == pytest.approx(0.004, rel=1e-9)
    assert fit.trim_steering == pytest.approx(-0.004 / 7.5, rel=1e-9)
    assert fit.r_squared == pytest.approx(1.0, abs=1e-12)
    # 0.23 s after being sent a command acts: samples 0.3 s and more after it see it, so every
    # delay in [0.2, 0.3) explains the data alike, and no other (no noise)
    assert fit.delay_range_s == pytest.approx((0.2, 0.3), abs=1e-12)
    assert fit.delay_consistent_s == pytest.approx((0.2, 0.3), abs=1e-12)
    assert fit.delay_scan_s == pytest.approx((-0.5, 1.0), abs=1e-12) and fit.problem() is None
    # every delay is judged on the same samples: those with a command in effect at all of them
    # (the first 1.1 s have none 1 s after it was sent); at the best delay the first 0.3 s have none
    assert fit.samples == 2000 - 11
    assert fit.left_out == {"not_finite": 0, "slow": 0, "no_recent_command": 3, "scan_overlap": 8}
    # C and m enter (4.5) only as C/m: the same data told of twice the mass give twice the C_y
    double = identify_side_force(data, IdentificationConfig(kite_mass=40.0))
    assert double.cy == pytest.approx(15.0, rel=1e-9)


def test_samples_after_the_commands_stop_are_left_out_not_flown_on_the_last_command():
    """A controller deactivated mid-flight (the pilot's again) sends nothing: the last command
    is not in effect for the rest of the bag (it had been, and C_y came out 19 % low)."""
    data = _synthetic(delay=0.0, cy=6.3, cy0=0.0, mass=13.0, commands=1700)
    fit = identify_side_force(data, IdentificationConfig(kite_mass=13.0))
    assert fit.cy == pytest.approx(6.3, rel=1e-9) and fit.problem() is None
    # at the best delay, 0, the last command, sent at 169.9 s, is in effect until 170.4 s
    # (max_command_age 0.5 s): the 295 samples after it (and the first) have none; every delay
    # is judged on the same samples, so those the scan's ends leave without one go too (at
    # −0.5 s the last command acts at 169.4 s: none from 170.0 s on)
    assert fit.left_out["no_recent_command"] == 1 + 295 and fit.left_out["scan_overlap"] == 10 + 5
    assert fit.samples == 2000 - 311


def test_a_recorder_clock_ahead_of_the_sensor_s_gives_a_negative_delay_or_says_the_scan_is_too_short():
    data = _synthetic(delay=0.0, cy=6.3, cy0=0.0, mass=13.0)
    ahead = _with(data, command_ns=data.command_ns + 300_000_000)  # log times 0.3 s late
    fit = identify_side_force(ahead, IdentificationConfig(kite_mass=13.0))
    assert fit.cy == pytest.approx(6.3, rel=1e-9) and fit.delay_range_s == pytest.approx((-0.3, -0.2), abs=1e-12)
    # 0.7 s ahead lies beyond the scan's −0.5 s: the best delay in it fits worse, and touches its end
    far = identify_side_force(_with(data, command_ns=data.command_ns + 700_000_000),
                              IdentificationConfig(kite_mass=13.0))
    assert far.problem().startswith("the delays that fit best reach the end of the scan [-0.5, 1] s")
    assert identify_side_force(_with(data, command_ns=data.command_ns + 700_000_000),
                               IdentificationConfig(kite_mass=13.0, min_delay=-1.0)).cy == pytest.approx(6.3, rel=1e-9)


def test_a_fixed_delay_and_a_window_are_respected_and_bad_data_are_refused_in_one_line():
    data = _synthetic(delay=0.0, cy=6.0, cy0=0.0, mass=13.0, n=300)
    fit = identify_side_force(data, IdentificationConfig(kite_mass=13.0), delay=0.05)
    assert fit.delay_range_s == pytest.approx((0.05, 0.05)) and fit.cy == pytest.approx(6.0, rel=1e-9)
    wrong = identify_side_force(data, IdentificationConfig(kite_mass=13.0), delay=0.25)
    assert wrong.r_squared < fit.r_squared
    assert data.window(10.0, 19.95).stamp_ns.tolist() == (100_000_000 * np.arange(100, 200)).tolist()
    with pytest.raises(ValueError, match=r"^the steering varied by less than 0.0001 rad"):
        identify_side_force(_with(data, command=np.full_like(data.command, 0.01)))
    with pytest.raises(ValueError, match=r"^39 usable samples .* at least 100 are needed"):
        identify_side_force(data.window(0.0, 4.95))
    with pytest.raises(ValueError, match=r"^289 usable samples .* at least 600 are needed"):  # 3 a stretch
        identify_side_force(data, IdentificationConfig(segments=200))
    with pytest.raises(ValueError, match=r"^acceleration has shape \(299, 3\): must be \(300, 3\)"):
        identify_side_force(_with(data, acceleration=data.acceleration[:-1]))
    with pytest.raises(ConfigError, match=r"^identify.min_delay = -0.5 and max_delay = -1.0 are out of range: "
                                          r"min_delay must be <= max_delay \[s\]$"):
        IdentificationConfig(max_delay=-1.0)
    # a sample with a NaN, one that is no rotation and one too slow are left out, by reason
    acc = data.acceleration.copy()
    acc[20] = np.nan
    att = data.attitude.copy()
    att[21] *= 2.0
    air = data.apparent_wind.copy()
    air[22] = [1.0, 0.0, 0.0]
    fit = identify_side_force(_with(data, acceleration=acc, attitude=att, apparent_wind=air),
                              IdentificationConfig(kite_mass=13.0))
    assert fit.left_out == {"not_finite": 2, "slow": 1, "no_recent_command": 1, "scan_overlap": 10}
    assert fit.cy == pytest.approx(6.0, rel=1e-9)


def test_steering_that_varied_in_too_few_stretches_gives_no_standard_error_to_fly_on():
    data = _synthetic(delay=0.0, cy=6.0, cy0=0.0, mass=13.0, n=1000, hold_from=80)  # one stretch of ten steered
    fit = identify_side_force(data, IdentificationConfig(kite_mass=13.0))
    assert fit.cy == pytest.approx(6.0, rel=1e-9)
    assert fit.batches_used == 1 and math.isnan(fit.cy_standard_error)
    assert fit.problem().startswith("the steering varied in only 1 of 10 stretches of the flight")


@pytest.fixture(scope="module")
def calm_run(tmp_path_factory):
    """40 s of the thesis' kite in calm air, the actuator 0.12 s behind the commands."""
    out = tmp_path_factory.mktemp("identify") / "run"
    cfg = SimulationConfig(settings=RunSettings(duration=40.0, actuation_latency=0.12))
    run_to_directory(cfg, out, plots=False)
    return out, cfg


def _run_main(capsys, *args) -> dict:
    assert main([*map(str, args), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_the_plant_s_side_force_slope_is_its_lift_slope_for_the_kite_node_s_mass(calm_run, capsys):
    out, cfg = calm_run
    node_mass = float(KitePlant(cfg.plant).masses[-1])  # the kite and half its tether element, 13.07 kg
    fit = _run_main(capsys, out, "--kite-mass", repr(node_mass))
    # the side force along body y is ½ρv²S C_S(u), C_S = C_L of the symmetric NACA 0018; only the
    # kite–pod element's drag leaks into body y
    assert fit["cy"] == pytest.approx(lift_curve().slope(0.0), rel=2e-3)
    assert abs(fit["cy0"]) < 1e-4
    # commands act 0.12 s after they are sent (the lockstep answers at the stamp): one sample
    # period of delays explains the side force alike, and it holds the true one
    assert fit["delay_range_s"] == fit["delay_consistent_s"] == [0.1, 0.2]
    # the first 1.1 s have no command sent a second (the scan's longest delay) before them
    assert fit["r_squared"] > 0.9999 and fit["samples"] == fit["message_counts"]["sets"] - 11 == 390
    assert fit["problem"] is None


def test_a_run_directory_is_fitted_for_the_law_it_flew_and_its_parameters_fly(calm_run, capsys, tmp_path):
    out, cfg = calm_run
    own = _run_main(capsys, out, "--params-out", tmp_path / "cy.yaml")
    assert own["kite_mass"] == cfg.side_force_mass() == 13.0 and own["config"] is not None
    bare = _run_main(capsys, out, "--no-config")
    # the thesis' 20 kg, the library's default a hardware user starts from: C/m is what the data
    # fix, so C_y comes out 20/13 as large (docs/controller.md, deviation 11, from the data)
    assert bare["kite_mass"] == 20.0 and bare["config"] is None
    assert bare["cy"] == pytest.approx(own["cy"] * 20.0 / 13.0, rel=1e-12)
    params = yaml.safe_load((tmp_path / "cy.yaml").read_text())["/**/kite_controller"]["ros__parameters"]
    assert params == {"kite_mass": 13.0, "kite_area": 11.0, "air_density": 1.225, "initial_cy": own["cy"]}
    law = AdaptiveControllerConfig.from_dict(params)
    assert law.initial_cy == own["cy"] and law.kite_mass == 13.0


def test_refusals_are_one_line_with_exit_status_2(calm_run, tmp_path, capsys):
    out, _ = calm_run
    assert main([str(out), "--kite-mass", "-1"]) == 2
    assert capsys.readouterr().err == ("kite-identify: identify.kite_mass = -1.0 is out of range: must be >= 0.01 "
                                       "and <= 10000.0 [kg]\n")
    assert main([str(out), "--end", "5"]) == 2
    assert "usable samples" in capsys.readouterr().err
    assert main([str(out), "--start", "9", "--end", "5"]) == 2
    assert capsys.readouterr().err == "kite-identify: --end 5 is out of range: must be >= --start 9 [s]\n"
    assert main([str(tmp_path / "nothing")]) == 2
    assert capsys.readouterr().err.startswith("kite-identify: ")
    # an open-loop flight sends no steering: nothing to fit against
    still = tmp_path / "open_loop"
    run_to_directory(SimulationConfig(settings=RunSettings(duration=5.0, controller="none")), still, plots=False)
    assert main([str(still)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "kite/steering" in err


def test_noisy_late_sensors_in_turbulence_still_give_the_slope_within_its_error(tmp_path, capsys):
    """The setting of `acceptance.py supervised_noise` (pod-grade noise on every channel) at σ = 1.2,
    with 0.13 s of measurement and 0.07 s of actuation latency: what a hardware flight gives."""
    sensors = SensorConfig(latency=0.13, noise_position=0.05, noise_velocity=0.05, noise_acceleration=0.5,
                           noise_apparent_wind=0.3, noise_attitude=0.01)
    gusts = TurbulenceConfig(model="simplified_dryden", sigma_longitudinal=1.2, sigma_lateral=1.2, sigma_vertical=1.2)
    cfg = SimulationConfig(settings=RunSettings(duration=120.0, actuation_latency=0.07, seed=1), sensors=sensors,
                           turbulence=gusts)
    run_to_directory(cfg, tmp_path / "run", plots=False)
    node_mass = float(KitePlant(cfg.plant).masses[-1])
    fit = _run_main(capsys, tmp_path / "run", "--kite-mass", repr(node_mass))
    slope = lift_curve().slope(0.0)
    assert abs(fit["cy"] - slope) < 3.0 * fit["cy_standard_error"] and fit["cy"] == pytest.approx(slope, rel=0.01)
    # sent at the release (0.13 s after the stamp), acting 0.07 s later, i.e. at the stamp two
    # samples on, where that sample was taken before it: [0.07, 0.17) fits best, and holds it
    assert fit["delay_range_s"] == [0.07, 0.17]
    lo, hi = fit["delay_consistent_s"]
    assert lo <= 0.07 < 0.17 <= hi and fit["problem"] is None


def _rewrite(src, dst, *, flip: bool = False, steering_topic: str | None = None, log_shift_ns=0,
             steering_type: str | None = None):
    """A copy of bag ``src`` with the steering's sign flipped, moved to another topic (under
    another type), or the log times shifted (a recorder's clock ahead of the sensor's; a
    function of the message: its own shift)."""
    from kite_msgs_py import bag, cdr, topics

    shift = log_shift_ns if callable(log_shift_ns) else (lambda m: log_shift_ns)
    with bag.BagWriter(dst) as w:
        for m in bag.read_messages(src):
            data, topic, msgtype = bytes(m.data), topics.relative(m.topic), m.msgtype
            if topic == topics.STEERING:
                if flip:
                    data = cdr.cdr_float64(-cdr.float64_from_cdr(m.data))
                topic = steering_topic or topic
                msgtype = steering_type or msgtype
            w.write(topic, data, m.log_time_ns + shift(m), msgtype=msgtype)
    return dst


def test_an_actuator_that_steers_the_wrong_way_round_is_told_and_gets_no_parameters(calm_run, tmp_path, capsys):
    """The same flight with every command's sign flipped in the bag: what a pod wired the
    other way round records (the kite turning right on a positive u)."""
    out, _ = calm_run
    flipped = _rewrite(out / "bag", tmp_path / "flipped", flip=True)
    assert main([str(flipped), "--params-out", str(tmp_path / "cy.yaml")]) == 1
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "C_y = -9.6" in captured.err and "1/rad is negative" in captured.err
    assert "reverse the actuator's sign" in captured.err and "cy.yaml not written" in captured.err
    assert not (tmp_path / "cy.yaml").exists() and "kite-controller parameters" not in captured.out
    assert identify_side_force(_synthetic(0.0, 6.0, 0.0, 13.0)).problem() is None
    # a steering that shows no side force: a command that never reached the actuator
    data = _synthetic(0.0, 6.0, 0.0, 13.0, n=300)
    deaf = FlightData(data.stamp_ns, data.acceleration, data.apparent_wind, data.attitude, data.command_ns,
                      np.random.default_rng(9).permutation(data.command))
    fit = identify_side_force(deaf)
    assert fit.r_squared < 0.05
    assert fit.problem().startswith("the steering explains only ") and "no clear side force" in fit.problem()


def test_a_pod_s_own_steering_topic_and_a_recorder_clock_ahead_are_fitted_and_far_clocks_refused(calm_run, tmp_path,
                                                                                                   capsys):
    out, cfg = calm_run
    own = _run_main(capsys, out, "--no-config")
    moved = _rewrite(out / "bag", tmp_path / "pod", steering_topic="pod/steering_applied")
    assert main([str(moved)]) == 2
    assert "has no /kite/steering (the steering to fit the side force against" in capsys.readouterr().err
    fit = _run_main(capsys, moved, "--steering-topic", "pod/steering_applied")
    assert fit["cy"] == own["cy"] and fit["steering_topic"] == "/pod/steering_applied"
    # every log time 0.7 s late (the recorder's clock ahead): the sets' own log lag extends the
    # scan below −0.5 s, and the commands acting 0.12 s after they were sent give [−0.6, −0.5)
    ahead = _rewrite(out / "bag", tmp_path / "ahead", log_shift_ns=700_000_000)
    fit = _run_main(capsys, ahead)
    # (7 samples fewer: with log times 0.7 s late the scan's longest delay, 1 s, leaves no command
    # in effect before 1.8 s)
    assert fit["cy"] == pytest.approx(own["cy"], rel=1e-4) and fit["samples"] == own["samples"] - 7
    assert fit["delay_range_s"] == [-0.6, -0.5] and fit["problem"] is None
    assert fit["delay_scan_s"] == [-0.8, 1.0]
    # given a scan that stops short, the best delay in it is said to reach its end (exit 1)
    assert main([str(ahead), "--min-delay", "-0.5"]) == 1
    assert "reach the end of the scan [-0.5, 1] s" in capsys.readouterr().err
    far = _rewrite(out / "bag", tmp_path / "far", log_shift_ns=100_000_000_000)
    assert main([str(far)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kite-identify: the measurement sets' log times lie 100 to 100 s (median 100 s) after their "
                          "stamps: the recorder's clock runs so far ahead") and err.count("\n") == 1
    # sim time against an epoch clock: two clocks, no scan bridges them
    epoch = _rewrite(out / "bag", tmp_path / "epoch", log_shift_ns=1_800_000_000 * 10**9)
    assert main([str(epoch)]) == 2
    assert "are on two different clocks (a bag of sim time against a sensor's wall clock?)" in capsys.readouterr().err


def test_the_options_are_checked_before_the_bag_is_read(calm_run, tmp_path, capsys):
    out, _ = calm_run
    assert main([str(tmp_path / "nothing"), "--start", "9", "--end", "5"]) == 2
    assert capsys.readouterr().err == "kite-identify: --end 5 is out of range: must be >= --start 9 [s]\n"
    assert main([str(out), "--delay", "0.1", "--max-delay", "0.5"]) == 2
    assert "--delay fixes the delay: it cannot be given with --min-delay / --max-delay" in capsys.readouterr().err
    assert main([str(out), "--start", "100"]) == 2
    assert "no measurement set is stamped within --start 100 / --end 40 s of the first" in capsys.readouterr().err
    assert main([str(out), "--node", "ns/ctl"]) == 2
    assert "--node 'ns/ctl' is not allowed" in capsys.readouterr().err
    assert main([str(out), "--node", "pod_law", "--params-out", str(tmp_path / "p.yaml")]) == 0
    assert list(yaml.safe_load((tmp_path / "p.yaml").read_text())) == ["/**/pod_law"]


def test_a_straggler_does_not_stretch_the_scan_and_a_clock_step_is_no_fit(calm_run, tmp_path, capsys):
    from kite_msgs_py import topics

    out, _ = calm_run
    own = _run_main(capsys, out, "--no-config")
    # one attitude logged 6 s late (a link that queued it): the scan is bounded by the smallest
    # log lag, not the largest, so it neither stretches nor costs samples
    late = _rewrite(out / "bag", tmp_path / "late", log_shift_ns=lambda m: 6 * 10**9 if (
        m.topic == topics.absolute(topics.ATTITUDE) and m.log_time_ns == 20 * 10**9) else 0)
    fit = _run_main(capsys, late)
    assert fit["delay_scan_s"] == [-0.5, 1.0] and fit["samples"] == own["samples"] and fit["cy"] == own["cy"]
    # every attitude recorded twice, byte for byte (two recorders' bags merged): the same parts
    from kite_msgs_py import bag

    twice = tmp_path / "twice"
    with bag.BagWriter(twice) as w:
        for m in bag.read_messages(out / "bag"):
            for _ in range(2 if m.topic == topics.absolute(topics.ATTITUDE) else 1):
                w.write(topics.relative(m.topic), bytes(m.data), m.log_time_ns, msgtype=m.msgtype)
    fit = _run_main(capsys, twice)
    assert fit["samples"] == own["samples"] and fit["cy"] == own["cy"]
    assert "repeated_stamps" not in fit["message_counts"]
    # the recorder's clock stepped 3 s ahead at 20 s: no one delay explains the flight (exit 1,
    # also with a scan wide enough for both halves); each half alone fits
    step = _rewrite(out / "bag", tmp_path / "step", log_shift_ns=lambda m: 3 * 10**9 if m.log_time_ns >= 20 * 10**9
                    else 0)
    assert main([str(step), "--min-delay", "-5"]) == 1
    assert "an error over 10 %: the flight's stretches disagree" in capsys.readouterr().err
    assert _run_main(capsys, step, "--end", "19")["problem"] is None


def test_a_steering_topic_of_another_type_or_a_measurement_is_named(calm_run, tmp_path, capsys):
    out, _ = calm_run
    other = _rewrite(out / "bag", tmp_path / "other", steering_topic="pod/steering_applied",
                     steering_type="std_msgs/msg/Float32")
    assert main([str(other), "--steering-topic", "pod/steering_applied"]) == 2
    assert ("holds no steering on /pod/steering_applied that was flown (its messages are std_msgs/msg/Float32, not "
            "std_msgs/msg/Float64)") in capsys.readouterr().err
    assert main([str(out), "--steering-topic", "kite/position"]) == 2
    assert "--steering-topic kite/position is a measurement topic, not the steering" in capsys.readouterr().err
    assert main([str(out), "--steering-topic", ""]) == 2
    assert "--steering-topic '' is not allowed: must be a topic name" in capsys.readouterr().err
    assert main([str(out), "--node", "1x"]) == 2
    assert "--node '1x' is not allowed: must be a ROS node name" in capsys.readouterr().err


def test_sparse_but_exact_steering_times_the_delay_and_noise_does_not_refuse_a_clear_slope():
    """Two big turns and a 0.2-mrad dither, no noise: every other delay fits far worse, though
    its excess sits in two stretches of ten (a paired batch t alone cannot reject it). And a
    side force buried in noise (R² 0.3) with a clear slope is a fit, not 'no side force'."""
    data = _synthetic(delay=0.0, cy=6.0, cy0=0.0, mass=13.0)
    u = np.full(len(data.command), 0.0)
    u[300:330] = 0.015
    u[1400:1430] = -0.015
    u += 0.0002 * np.sin(np.arange(len(u)))
    side_u = u.copy()
    # the synthetic side force for this steering: rebuild the acceleration along body y
    R = np.array([__import__("kite_msgs_py.frames", fromlist=["x"]).matrix_from_quaternion(q) for q in data.attitude])
    y = R[:, :, 1]
    qs = 0.5 * 1.225 * np.einsum("ij,ij->i", data.apparent_wind, data.apparent_wind) * 11.0
    applied = np.concatenate(([0.0], side_u[:-1]))  # the command sent at the last stamp
    spec = data.acceleration - np.array([0.0, 0.0, -9.81])
    spec += y * ((qs * 6.0 * applied) / 13.0 - np.einsum("ij,ij->i", spec, y))[:, None]
    exact = _with(data, command=u, acceleration=spec + np.array([0.0, 0.0, -9.81]))
    fit = identify_side_force(exact, IdentificationConfig(kite_mass=13.0))
    assert fit.cy == pytest.approx(6.0, rel=1e-9) and fit.delay_consistent_s == pytest.approx((0.0, 0.1), abs=1e-12)
    assert fit.problem() is None
    rng = np.random.default_rng(3)
    noisy = _with(data, acceleration=data.acceleration + y * rng.normal(0.0, 30.0, len(y))[:, None])
    fit = identify_side_force(noisy, IdentificationConfig(kite_mass=13.0))
    assert fit.r_squared < 0.5 and fit.cy == pytest.approx(6.0, rel=0.1) and fit.problem() is None
    # so noisy a side force does not time the delay: said, not refused
    assert fit.notes() == [f"the delay is not well timed: delays from {fit.delay_consistent_s[0]:g} to "
                           f"{fit.delay_consistent_s[1]:g} s fit about as well as the best, 0 to 0.1 s (a noisy side "
                           "force, or a delay that changed during the flight)"]


def test_a_delay_that_changed_during_the_flight_is_no_fit():
    """The commands' clock stepped 3 s ahead half-way (a recorder's clock set by chrony in
    flight): neither delay explains the whole flight."""
    data = _synthetic(delay=0.0, cy=6.0, cy0=0.0, mass=13.0)
    sent = data.command_ns.copy()
    sent[1000:] += 3 * 10**9
    fit = identify_side_force(_with(data, command_ns=sent), IdentificationConfig(kite_mass=13.0, min_delay=-5.0))
    assert fit.problem().startswith(f"C_y = {fit.cy:.3g} ± ") and "a recorder clock that stepped?" in fit.problem()
    assert identify_side_force(data.window(None, 99.0), IdentificationConfig(kite_mass=13.0)).problem() is None


def test_the_hardware_guide_s_transcript_is_what_the_command_it_names_prints(tmp_path, capsys, monkeypatch):
    """docs/hardware.md, section 4: its run file (the noise of acceptance.py's NOISY_SENSORS),
    its kite-fly command and kite-identify's output, line for line (the run file had been
    named only, not given; a review)."""
    import importlib.util
    from pathlib import Path

    from kite_sim.cli import fly

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("acceptance_for_doc", root / "scripts" / "acceptance.py")
    acceptance = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(acceptance)
    guide = (root / "docs" / "hardware.md").read_text()
    section = guide[guide.index("## 4. Identify the kite"):guide.index("## 5. The controller")]
    script = section[section.index("cat > noisy.yaml <<'EOF'\n"):]
    script = script[:script.index("```")].splitlines()
    end = script.index("EOF")
    run_file = "\n".join(script[1:end]) + "\n"
    assert yaml.safe_load(run_file) == {"sensors": acceptance.NOISY_SENSORS}
    (tmp_path / "noisy.yaml").write_text(run_file)
    (command,) = [line for line in script[end + 1:] if line.strip()]
    args = command.split()[1:]
    assert command.startswith("kite-fly ") and args[args.index("--out") + 1] == "runs/pilot"
    assert args[args.index("--config") + 1] == "noisy.yaml"
    monkeypatch.chdir(tmp_path)  # the transcript's paths are relative
    assert fly.main([*args, "--no-plots"]) == 0
    capsys.readouterr()
    block = section[section.index("$ kite-identify runs/pilot"):]
    block = block[:block.index("```")].splitlines()
    assert block[0] == "$ kite-identify runs/pilot --no-config --params-out kite1_cy.yaml"
    assert main(block[0].split()[2:]) == 0
    printed = capsys.readouterr().out.splitlines()
    # (the parameter's every digit aside: another CPU's libm may round its last ones otherwise)
    value = [i for i, line in enumerate(block[1:]) if line.startswith("    initial_cy: ")]
    assert len(value) == 1 and len(printed) == len(block) - 1
    assert float(printed[value[0]].split(": ")[1]) == pytest.approx(float(block[1 + value[0]].split(": ")[1]), rel=1e-9)
    assert [line for i, line in enumerate(printed) if i != value[0]] == [
        line for i, line in enumerate(block[1:]) if i != value[0]]
