"""The ROS 2 stack (kite-fly --transport ros): equivalence with the in-process loop, exact
latency, clean shutdown on SIGTERM, a readable bag after SIGKILL of the recorder.

Every kite-fly run gets its own ROS_DOMAIN_ID (from the pid and a counter) with discovery
limited to localhost; every process is started in its own session and killed (process
group) in a finally, so nothing outlives a test, and every wait is bounded.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ros_domains import next_domain

from kite_msgs_py import topics
from kite_msgs_py.bag import BagReader, is_complete, read_messages
from kite_sim.bagrun import diagnostics_from_bag, read_bag
from kite_sim import nodes
from kite_msgs_py.cdr import stamp_from_cdr
from process_group import stop_group

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 150.0




def ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def spawn(cmd: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """Start ``cmd`` in its own session (so its whole process group can be killed)."""
    with open(log, "wb") as fh:
        return subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, grace_s: float = 15.0) -> int | None:
    """Signal ``proc``'s group, wait up to ``grace_s``, then kill the group; returns the exit code."""
    return stop_group(proc, sig, grace_s)


def graph_processes(marker: str) -> list[int]:
    """Pids of live processes whose command line mentions ``marker`` (a run directory)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().split()[2]
        except OSError:
            continue
        if marker in cmd and state != "Z":
            out.append(int(d.name))
    return out


def kite_fly(out: Path, *opts: str, domain: int | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "kite_sim.cli.fly", "--out", str(out), "--no-plots", "--json", *opts]
    out.parent.mkdir(parents=True, exist_ok=True)
    return spawn(cmd, ros_env(domain if domain is not None else next_domain()), out.parent / f"{out.name}.log")


def run_kite_fly(out: Path, *opts: str) -> dict:
    proc = kite_fly(out, *opts)
    try:
        proc.wait(timeout=RUN_TIMEOUT_S)
    finally:
        stop(proc)
    assert not graph_processes(str(out)), "a node outlived kite-fly"
    return json.loads((out / "summary.json").read_text())


def inprocess(out: Path, *opts: str) -> dict:
    from kite_sim.cli.fly import main

    assert main(["--transport", "inprocess", "--out", str(out), "--no-plots", "--json", *opts]) == 0
    return json.loads((out / "summary.json").read_text())


def decoded(bag: Path) -> dict[str, list]:
    """topic -> [(log time, flat float64 values)] of the contract topics, in bag order."""
    out = collections.defaultdict(list)

    def flat(x, acc):
        if isinstance(x, dict):
            for v in x.values():
                flat(v, acc)
        elif isinstance(x, list):
            for v in x:
                flat(v, acc)
        elif isinstance(x, (int, float)) and not isinstance(x, bool):
            acc.append(float(x))
        return acc

    wanted = [*topics.BAG_TOPICS, topics.POWER_SETTING, topics.REEL_SPEED, topics.SIM_TRUTH]
    for topic, log, d in BagReader(bag, topics=wanted, decode="dict"):
        out[topics.relative(topic)].append((log, np.array(flat(d, []))))
    return out


def fly_both_transports(tmp_path: Path, *opts: str) -> tuple[dict, dict, dict]:
    """kite-fly ``opts`` in-process and on the ROS graph: (in-process summary, ROS summary, the
    ROS bag decoded), the ROS run completed and both bags equal in value."""
    ref = inprocess(tmp_path / "inprocess", *opts)
    ros = run_kite_fly(tmp_path / "ros", *opts)
    assert ros["status"] == "completed", ros.get("status_reason")
    a, b = decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag")
    assert_same_values(a, b)
    return ref, ros, b


def truth_value(values: np.ndarray, name: str) -> float:
    """One scalar of a flattened sim/truth message: its JointState positions are its last numbers."""
    names = topics.SIM_TRUTH_NAMES
    return float(values[len(values) - len(names) + names.index(name)])


def assert_same_values(a: dict, b: dict, rtol: float = 1e-9, own_set_ages: bool = False) -> list[float]:
    """Every value of every contract topic and sim/truth equal. ``own_set_ages``: the
    controller of ``b`` ran on its own (wall) clock, so its telemetry's set_age (the last
    tracking value) is its own latency, not the release instant's; those ages are returned."""
    ages = []
    for topic in [*topics.BAG_TOPICS, topics.SIM_TRUTH]:
        assert len(a[topic]) == len(b[topic]) > 0, topic
        for (_, x), (_, y) in zip(a[topic], b[topic]):
            if own_set_ages and topic == topics.TRACKING:
                assert topics.TRACKING_NAMES[-1] == "set_age"
                ages.append(y[-1])
                x, y = x[:-1], y[:-1]
            np.testing.assert_allclose(y, x, rtol=rtol, atol=0.0, err_msg=topic)
    return ages


# ---------------------------------------------------------------------------- tests
def test_ros_graph_flies_exactly_like_the_inprocess_loop(tmp_path):
    opts = ("--duration", "24", "--turbulence", "1.2", "--seed", "3")
    ref = inprocess(tmp_path / "inprocess", *opts)
    ros = run_kite_fly(tmp_path / "ros", *opts)
    assert ros["status"] == "completed", ros.get("status_reason")
    assert ros["answer_timeouts"] == 0
    a, b = decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag")
    assert_same_values(a, b)
    # the measurement sets, commands, wind and truth are logged at the same sim times too
    for topic in [*topics.MEASUREMENT_TOPICS, topics.STEERING, topics.REFERENCE, topics.WIND, topics.SIM_TRUTH]:
        assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]], topic
    assert ref["mean_tracking_error"] is not None
    assert ros["mean_tracking_error"] == pytest.approx(ref["mean_tracking_error"], rel=1e-9)
    assert ros["mean_cross_track_error"] == pytest.approx(ref["mean_cross_track_error"], rel=1e-9)
    assert ros["settle_s"] == ref["settle_s"] and ros["measurements"] == ref["measurements"] == 241
    for name in ("trajectory.png", "steering.png"):
        assert not (tmp_path / "ros" / name).exists()  # --no-plots
    assert (tmp_path / "ros" / "config.yaml").exists() and is_complete(tmp_path / "ros" / "bag")
    # every subscriber acknowledged the plant's last messages before it exited (with Fast DDS's
    # default 3-s heartbeat none was asked to in time: each run waited out the plant's second)
    assert "last messages acknowledged by every subscriber in" in (tmp_path / "ros" / "ros" / "plant.log").read_text()


def test_a_controller_on_the_wall_clock_flies_the_realtime_graph_as_the_inprocess_loop(tmp_path):
    """--realtime --wall-clock: kite-controller runs as on hardware (use_sim_time false, its stamp
    check on, its watchdog on a wall timer) behind kite-clock-bridge, which stamps the sets with
    the wall time and maps the answers back. Answered in time, it flies the sim-time numbers
    exactly (its law sees only stamp differences, and the map is integer nanoseconds), drops no
    part for its stamp, and the bag is the ordinary sim-time bag."""
    opts = ("--duration", "4", "--turbulence", "1.2", "--seed", "3", "--latency", "0.1")
    inprocess(tmp_path / "inprocess", *opts)
    for attempt in range(3):
        # "answered in time" is a premise the machine must keep: each answer within 50 ms of
        # wall time (half a sample period), no instant begun late. A run in which the box
        # (the other test worker's numpy, CI) did not keep it is flown again, at most twice;
        # a controller that is slow every time still fails the assertions below
        if attempt:
            shutil.rmtree(tmp_path / "ros")
        ros = run_kite_fly(tmp_path / "ros", *opts, "--realtime", "--wall-clock")
        if not (ros.get("realtime_late_instants") or ros.get("answer_timeouts") or ros.get("late_answers")):
            break
    assert ros["status"] == "completed", ros.get("status_reason")
    assert ros["answer_timeouts"] == 0 and ros["late_answers"] == 0
    assert ros["controller_clock"] == "wall" and ros["controller_parts_rejected_stamp"] == 0
    bag = tmp_path / "ros" / "bag"
    ages = assert_same_values(decoded(tmp_path / "inprocess" / "bag"), decoded(bag), own_set_ages=True)
    # its ages are its wall clock's: the sets reach it 0.1 s after their stamps (the sensors'
    # latency, paced to the wall clock), plus the way through the bridge
    assert len(ages) == 40 and all(0.099 <= age < 1.0 for age in ages), ages
    params = (tmp_path / "ros" / "ros" / "params.yaml").read_text()
    assert "use_sim_time: false" in params and "kite_clock_bridge" in params
    # every stamp in the bag is sim time, the controller's diagnostics' too (they came back through
    # the bridge; the last may be its wall-timer watchdog's, a little after the run's 4 s)
    diagnostics = list(read_messages(bag, [topics.DIAGNOSTICS]))
    assert diagnostics and max(stamp_from_cdr(m.data) for m in diagnostics) < 60_000_000_000
    assert "kitetrack/clock_bridge" in ros["final_diagnostics"] and "kitetrack/controller" in ros["final_diagnostics"]
    assert "origin" in (tmp_path / "ros" / "ros" / "bridge.log").read_text()


def test_an_ins_through_kite_nav_adapter_flies_the_graph_as_the_contract_sets_do(tmp_path):
    """--ins: kite-sensors reports each set as an INS in the kite would (nav_msgs/Odometry in an
    ENU frame with the velocity in its body frame, sensor_msgs/Imu with the specific force, a
    wind estimate) and kite-nav-adapter makes the measurement sets of it, as on hardware. Every
    set is made and answered; the sets, commands and truth equal the in-process run's to the
    round trip's rounding (the ENU map and back, ~1e-15), not bit for bit."""
    opts = ("--duration", "6", "--turbulence", "1.2", "--seed", "3", "--latency", "0.1")
    ref = inprocess(tmp_path / "inprocess", *opts)
    ros = run_kite_fly(tmp_path / "ros", *opts, "--ins")
    assert ros["status"] == "completed", ros.get("status_reason")
    assert ros["answer_timeouts"] == 0 and ros["measurement_source"] == "ins"
    assert ros["measurements"] == ref["measurements"] == 60
    counts = ros["nav_adapter"]
    assert counts["sets"] == counts["published"] == counts["odometry"] == 60
    assert all(counts[k] == 0 for k in ("decimated", "no_imu", "no_wind", "invalid", "out_of_order", "overflow",
                                        "restarts", "not_finite", "bad_messages"))
    assert ros["diagnostics"]["kitetrack/nav_adapter"]["level"] == "OK"  # its last report, as it exited
    a, b = decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag")
    # the adapter's measured wind direction: that of the mean of the 60 sets' wind at the kite
    # (the samples at 0-5.9 s; the one at 6 s is released after the run's end)
    wind = np.array([values[-3:] for _, values in a[topics.WIND]])[:60]
    azimuth = math.degrees(math.atan2(wind[:, 1].mean(), wind[:, 0].mean()))
    assert counts["wind_azimuth_deg"] == pytest.approx(azimuth, abs=0.051)  # reported to 0.1°
    assert counts["wind_from_measured_deg"] == pytest.approx((270.0 - azimuth) % 360.0, abs=0.051)
    for topic in [*topics.BAG_TOPICS, topics.SIM_TRUTH]:
        assert len(a[topic]) == len(b[topic]) > 0, topic
        for (_, x), (_, y) in zip(a[topic], b[topic]):
            np.testing.assert_allclose(y, x, rtol=1e-9, atol=1e-9, err_msg=topic)
    assert "kite_nav_adapter" in (tmp_path / "ros" / "ros" / "params.yaml").read_text()


def test_latencies_shift_release_and_command_by_exactly_their_values(tmp_path):
    opts = ("--duration", "3", "--latency", "0.13", "--actuation-latency", "0.05", "--turbulence", "0.8")
    inprocess(tmp_path / "inprocess", *opts)
    ros = run_kite_fly(tmp_path / "ros", *opts)
    assert ros["status"] == "completed", ros.get("status_reason")
    bag = tmp_path / "ros" / "bag"
    for topic in topics.MEASUREMENT_TOPICS:
        msgs = list(read_messages(bag, [topics.absolute(topic)]))
        assert len(msgs) == 29  # stamps 0.0 .. 2.8 s are released by 3.0 s
        assert all(m.log_time_ns - stamp_from_cdr(m.data) == 130_000_000 for m in msgs), topic
    # the same values as in-process: the 50 ms actuation delay is applied at the same instants
    assert_same_values(decoded(tmp_path / "inprocess" / "bag"), decoded(bag))


def test_winch_schedule_flies_on_the_ros_graph_as_in_process(tmp_path):
    """reel_start off the sample grid (1.05 s) and a 0.5-s ramp: the plant node applies the
    operator's 2 m/s through the same WinchSchedule as ClosedLoop, so the bags agree value for
    value, sim/truth's reel_speed included: N = 5 steps of 0.4 m/s at 1.05, 1.1, 1.2, 1.3, 1.4 s,
    so the samples read 0 up to 1.0 s, then 0.8, 1.2, 1.6, 2.0; the tether pays out their
    integral, 0.05·0.4 + 0.1·(0.8 + 1.2 + 1.6) + 1.6·2 = 3.58 m by 3 s."""
    opts = ("--reel-start", "1.05", "--reel-ramp", "0.5", "--duration", "3", "--reel-speed", "2", "--turbulence", "0.8")
    ref, ros, b = fly_both_transports(tmp_path, *opts)
    reel = [truth_value(values, "reel_speed") for _, values in b[topics.SIM_TRUTH]]
    assert reel[:11] == [0.0] * 11 and reel[11:16] == pytest.approx([0.8, 1.2, 1.6, 2.0, 2.0], rel=1e-12)
    assert ros["tether_length_end_m"] == pytest.approx(ref["tether_length_end_m"], rel=1e-12)
    assert ref["tether_length_end_m"] == pytest.approx(303.58, abs=1e-9)


def test_tension_winch_flies_on_the_ros_graph_as_in_process(tmp_path):
    """--winch tension: the plant node reads the ground force of each sample and sets the reel
    speed through the same runner.Winch as ClosedLoop, so the bags agree value for value."""
    opts = ("--winch", "tension", "--reel-speed", "3", "--reel-start", "1", "--duration", "4", "--turbulence", "1.2",
            "--seed", "4")
    ref, ros, b = fly_both_transports(tmp_path, *opts)
    reel = [truth_value(values, "reel_speed") for _, values in b[topics.SIM_TRUTH]]
    assert reel[:10] == [0.0] * 10 and max(reel) > 0.5  # it paid out from 1 s on
    assert ros["tether_length_end_m"] == pytest.approx(ref["tether_length_end_m"], rel=1e-12)
    assert ref["tether_length_end_m"] > 301.0


def test_pumping_winch_flies_on_the_ros_graph_as_in_process(tmp_path):
    """--winch pumping: the plant node runs the cycle (reel speed and power setting, from each
    sample's force and tether length) through the same runner.Winch as ClosedLoop, the
    operator's power setting giving way to it, so the bags agree value for value and the
    summaries' energies, taken from each bag's sim/truth, exactly. The reel-in recovers for
    the airspeed (``--reel-in-min-airspeed``, from the sample's apparent wind) on both."""
    opts = ("--winch", "pumping", "--reel-speed", "3", "--reel-start", "1", "--duration", "10",
            "--pumping-lengths", "300:301", "--reel-in-min-airspeed", "18")
    ref, ros, b = fly_both_transports(tmp_path, *opts)
    power = [truth_value(values, "power_setting") for _, values in b[topics.SIM_TRUTH]]
    assert min(power) < -0.1 and power[0] == 0.01  # it depowered to reel in
    assert ref["pumping_cycles"] >= 1 and ref["pumping_reel_in_recoveries"] >= 1
    for key in ("tether_length_end_m", "winch_energy_out_J", "winch_energy_in_J", "pumping_cycles",
                "pumping_mean_power_W", "pumping_reel_in_recoveries"):
        assert ros[key] == ref[key], key
    # the plant's last diagnostic counts the same recoveries
    plant = diagnostics_from_bag(read_bag(tmp_path / "ros" / "bag"))["kitetrack/plant"]["values"]
    assert float(plant["pumping_reel_in_recoveries"]) == ref["pumping_reel_in_recoveries"]
    assert plant["winch_phase"] in ("out", "in", "in, recovering")


def test_cycles_end_the_ros_run_at_the_same_instant_as_in_process(tmp_path):
    """--cycles 1: both transports stop at the first instant at which the controller's s_c is
    two figure eights (settling + one) past its first value; the plant reads s_c from the
    controller's tracking telemetry, so the bags and the summaries agree exactly."""
    opts = ("--cycles", "1", "--duration", "120", "--turbulence", "0.6", "--seed", "2")
    ref = inprocess(tmp_path / "inprocess", *opts)
    ros = run_kite_fly(tmp_path / "ros", *opts)
    assert ros["status"] == ref["status"] == "completed", ros.get("status_reason")
    assert 30.0 < ref["duration_s"] < 120.0 and ros["duration_s"] == ref["duration_s"]
    assert ros["cycles"] == ref["cycles"] and ros["settle_s"] == ref["settle_s"]
    assert ros["mean_tracking_error"] == pytest.approx(ref["mean_tracking_error"], rel=1e-9)
    assert_same_values(decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag"))
    # open loop there is no s_c: the whole duration, as in-process (it once waited 60 s for a
    # controller's telemetry that never comes, then failed)
    ol = run_kite_fly(tmp_path / "open", "--controller", "none", "--cycles", "1", "--duration", "3")
    assert ol["status"] == "completed" and ol["duration_s"] == 3.0, ol.get("status_reason")


def test_latency_compensation_flies_on_the_ros_graph_as_in_process(tmp_path):
    """--compensate-latency (controller.dead_time = 0.13 + 0.05 s): the node's law keeps its
    commands in flight exactly as the in-process one, so the bags agree value for value; and
    the commands differ from the uncompensated run's (the compensation is on)."""
    opts = ("--duration", "6", "--latency", "0.13", "--actuation-latency", "0.05", "--turbulence", "1.2", "--seed", "5")
    inprocess(tmp_path / "plain", *opts)
    ref = inprocess(tmp_path / "inprocess", *opts, "--compensate-latency")
    ros = run_kite_fly(tmp_path / "ros", *opts, "--compensate-latency")
    assert ros["status"] == ref["status"] == "completed", ros.get("status_reason")
    a, b = decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag")
    assert_same_values(a, b)
    plain = decoded(tmp_path / "plain" / "bag")
    assert [v for _, v in plain[topics.STEERING]] != [v for _, v in a[topics.STEERING]]
    # told only the actuation latency, the node measures the 0.13 s from the sets' ages on its
    # /clock and flies exactly as the law told the whole dead time
    measured = run_kite_fly(tmp_path / "measured", *opts, "--compensate-latency", "measured")
    assert measured["status"] == "completed", measured.get("status_reason")
    assert_same_values(a, decoded(tmp_path / "measured" / "bag"))


def test_jittered_latency_and_a_measured_dead_time_fly_on_the_ros_graph_as_in_process(tmp_path):
    """--latency-jitter: the sensors node releases each set at its own instant (stamp + 0.1 s +
    U[0, 0.04 s]), the plant steps to those instants, and the controller measures its dead time
    from the ages: the bags agree value for value, and their log times too."""
    opts = ("--duration", "6", "--latency", "0.1", "--latency-jitter", "0.04", "--actuation-latency", "0.05",
            "--turbulence", "1.2", "--seed", "4", "--compensate-latency", "measured")
    ref = inprocess(tmp_path / "inprocess", *opts)
    ros = run_kite_fly(tmp_path / "ros", *opts)
    assert ros["status"] == ref["status"] == "completed", ros.get("status_reason")
    a, b = decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag")
    assert_same_values(a, b)
    for topic in [*topics.MEASUREMENT_TOPICS, topics.STEERING]:
        assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]], topic
    logged = [t for t, _ in a[topics.POSITION]]  # logged when released
    assert len({t % 100_000_000 for t in logged}) > 10  # off the 0.1-s grid: each set's own delay


def test_reversed_flight_direction_flies_on_the_ros_graph_as_in_process(tmp_path):
    """--reference-direction reversed reaches kite-controller as its reference_direction
    parameter: the bags agree value for value, and the reference points differ from the
    thesis direction's (the curve is flown the other way)."""
    opts = ("--duration", "4", "--turbulence", "1.2", "--seed", "3")
    plain = inprocess(tmp_path / "plain", *opts)
    ref = inprocess(tmp_path / "inprocess", *opts, "--reference-direction", "reversed")
    ros = run_kite_fly(tmp_path / "ros", *opts, "--reference-direction", "reversed")
    assert ros["status"] == ref["status"] == plain["status"] == "completed", ros.get("status_reason")
    a, b = decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag")
    assert_same_values(a, b)
    thesis = decoded(tmp_path / "plain" / "bag")
    assert not np.allclose([v for _, v in thesis[topics.REFERENCE]], [v for _, v in a[topics.REFERENCE]])


def test_a_scheduled_reference_move_flies_on_the_ros_graph_as_in_process(tmp_path):
    """--move-reference reaches kite-controller as its reference_moves parameter, which moves
    the curve at the same set as the in-process runner does (as a change of its own
    reference_elevation): the bags agree value for value, and both hold the moving curve's
    paths with the same stamps and points."""
    opts = ("--duration", "5", "--turbulence", "1.2", "--seed", "3", "--move-reference", "1.5:2:29")
    ref = inprocess(tmp_path / "inprocess", *opts)
    ros = run_kite_fly(tmp_path / "ros", *opts)
    assert ros["status"] == ref["status"] == "completed", ros.get("status_reason")
    a, b = decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag")
    assert_same_values(a, b)

    inproc, graph = _reference_paths(tmp_path / "inprocess" / "bag"), _reference_paths(tmp_path / "ros" / "bag")
    # start-up, then the set at 1.5 s (the move's first step), every second of stamps while it moves,
    # and the arrival (0.035 rad on the sphere at 0.01 rad/s: 35 steps, the last at 5.0 s)
    assert [stamp for stamp, _ in inproc[1:]] == [1_500_000_000, 2_500_000_000, 3_500_000_000, 4_500_000_000,
                                                   5_000_000_000]
    assert [stamp for stamp, _ in graph] == [stamp for stamp, _ in inproc]
    for (_, x), (_, y) in zip(inproc, graph):
        np.testing.assert_array_equal(x, y)


def _reference_paths(bag: Path) -> list:
    from kite_msgs_py import conversions

    return [conversions.path_from_msg(msg) for _, _, msg in
            BagReader(bag, topics=[topics.absolute(topics.REFERENCE_PATH)], decode="message")]


@pytest.mark.parametrize("limit", [0.0, 0.3])
def test_gaps_in_the_data_fly_on_the_ros_graph_as_in_process(tmp_path, limit):
    """70 % of the samples lost, with measurement and actuation latency: the controller goes
    stale again and again, its watchdog ramps the command to neutral (for at most 0.3 s past
    its timeout with that stale_command_limit), and after each gap it re-acquires the
    reference, moving the curve through the kite where it is farther than
    acquire_move_distance (lowered to 1 mm so that it happens here). In sim time the watchdog
    acts at the instants kite_msgs_py.watchdog fixes, which kite-plant waits for, so every
    command goes out and acts at the same instant as in-process, and the bags agree value for
    value, the moving curve's paths included."""
    config = tmp_path / "stale.yaml"
    config.write_text(f"controller:\n  on_stale: neutral\n  acquire_move_distance: 0.001\n"
                      f"  stale_command_limit: {limit}\n")
    opts = ("--config", str(config), "--dropout", "0.7", "--duration", "10", "--turbulence", "1.2", "--seed", "3",
            "--latency", "0.05", "--actuation-latency", "0.03")
    ref = inprocess(tmp_path / "inprocess", *opts)
    ros = run_kite_fly(tmp_path / "ros", *opts)
    assert ros["status"] == ref["status"] == "completed", ros.get("status_reason")
    assert ref["stale_events"] >= 2 and ref["stale_commands"] > ref["stale_events"]
    # the plant waited for each watchdog command it predicted, and no other came
    assert ros["watchdog_commands"] == ros["stale_commands"] == ref["stale_commands"]
    assert ros["stale_events"] == ref["stale_events"]  # from the bag, as the runner counts them
    assert ros["unsolicited_commands"] == ros["answer_timeouts"] == 0
    a, b = decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag")
    assert_same_values(a, b)
    for topic in [*topics.MEASUREMENT_TOPICS, topics.STEERING, topics.SIM_TRUTH]:
        assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]], topic
    assert len(a[topics.STEERING]) == ref["measurements"] + ref["stale_commands"]
    inproc, graph = _reference_paths(tmp_path / "inprocess" / "bag"), _reference_paths(tmp_path / "ros" / "bag")
    assert len(inproc) > 2  # start-up, and curves moved by acquisitions after gaps
    assert [stamp for stamp, _ in graph] == [stamp for stamp, _ in inproc]
    for (_, x), (_, y) in zip(inproc, graph):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("delay", [0.0, 0.2])
def test_supervisor_flies_on_the_ros_graph_as_in_process(tmp_path, delay):
    """--supervise: kite-controller reads the run's plant as its prediction model from the file
    kite-fly writes (ros/supervisor_model.yaml), so its choices, and the bags, are the
    in-process loop's value for value; and the steering differs from the law alone's. With a
    supervisor_delay the node computes the choices in its background worker, the in-process
    loop inline: the same values."""
    run = tmp_path / "run.yaml"
    run.write_text(f"controller: {{supervisor_start: 2.0, supervisor_horizon: 2.0, supervisor_delay: {delay}}}\n")
    opts = ("--duration", "6", "--turbulence", "1.2", "--seed", "1", "--config", str(run))
    inprocess(tmp_path / "plain", *opts)
    ref = inprocess(tmp_path / "inprocess", *opts, "--supervise")
    ros = run_kite_fly(tmp_path / "ros", *opts, "--supervise")
    assert ros["status"] == ref["status"] == "completed", ros.get("status_reason")
    assert (tmp_path / "ros" / "ros" / "supervisor_model.yaml").exists()
    a, b = decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag")
    assert_same_values(a, b)
    plain = decoded(tmp_path / "plain" / "bag")
    assert [v for _, v in plain[topics.STEERING]] != [v for _, v in a[topics.STEERING]]


def _wait_for(predicate, timeout_s: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"kite-fly ended early ({proc.returncode}) while waiting for {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def _node_pid(out: Path, module: str) -> int:
    """The pid of the one node process of kite-fly's graph at ``out`` that runs ``module``."""
    pids = [p for p in graph_processes(str(out / "ros" / "params.yaml"))
            if module.encode() in Path(f"/proc/{p}/cmdline").read_bytes()]
    assert len(pids) == 1, f"{len(pids)} processes run {module}"
    return pids[0]


def _started(out: Path) -> bool:
    log = out / "ros" / "plant.log"
    return log.exists() and "starting the run" in log.read_text(errors="replace")


def test_sigterm_to_kite_fly_stops_every_node_and_leaves_an_indexed_bag(tmp_path):
    out = tmp_path / "run"
    proc = kite_fly(out, "--duration", "3000")
    try:
        _wait_for(lambda: _started(out), 90.0, "the run to start", proc)
        time.sleep(1.5)
        os.kill(proc.pid, signal.SIGTERM)  # kite-fly itself, not its group: it must stop the nodes
        code = proc.wait(timeout=60.0)
    finally:
        stop(proc)
    assert code == 143  # interrupted by SIGTERM, as an in-process run (128 + 15)
    assert not graph_processes(str(out))
    bag = out / "bag"
    assert is_complete(bag) and (bag / "metadata.yaml").exists()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = collections.Counter(c.topic for c, _, _ in reader.messages())
    assert counts["/kite/position"] > 10 and counts["/kite/steering"] >= counts["/kite/position"] - 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["measurements"] > 10
    # the plant's last sample, taken while it waited for the sensors' ack, is recorded too (it
    # was not, and every interrupted run warned of a recorder that fell behind by one sample)
    samples = json.loads((out / "ros" / "plant_stats.json").read_text())["samples"]
    assert counts[topics.absolute(topics.SIM_TRUTH)] == samples and "bag_missing_samples" not in summary
    assert "bag_missing_answers" not in summary  # every set the plant had answered is in the bag whole


def test_no_node_outlives_a_sigkilled_kite_fly_and_the_recorder_closes_its_bag(tmp_path):
    """SIGKILL to kite-fly itself (it cannot stop the nodes): each node has asked the kernel
    for SIGTERM when its parent dies, so none stays holding the domain (they did, adopted by
    init), and the recorder's SIGTERM closes the bag, indexed."""
    out = tmp_path / "run"
    proc = kite_fly(out, "--duration", "3000")
    try:
        _wait_for(lambda: _started(out), 90.0, "the run to start", proc)
        time.sleep(1.5)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10.0)
        _wait_for(lambda: not graph_processes(str(out / "ros" / "params.yaml")), 30.0, "every node to stop")
    finally:
        stop(proc)
        for pid in graph_processes(str(out)):
            os.kill(pid, signal.SIGKILL)
    bag = out / "bag"
    assert is_complete(bag) and (bag / "metadata.yaml").exists()


def test_two_runs_in_one_domain_stop_instead_of_mixing_their_messages(tmp_path):
    """Two kite-fly runs given the same ROS_DOMAIN_ID would each record the other's kite (a
    QA pass found a 'completed' run with both kites in its bag), and the second's nodes could
    stall the first: the second sees the first's /clock before it starts a node and stops
    with an error that says so; the first flies on undisturbed."""
    domain = next_domain()
    a, b = tmp_path / "a", tmp_path / "b"
    first = kite_fly(a, "--duration", "3000", domain=domain)
    second = None
    try:
        _wait_for(lambda: _started(a), 90.0, "the first run to start", first)
        second = kite_fly(b, "--duration", "3000", domain=domain)
        assert second.wait(timeout=90.0) == 1
        first_code = stop(first)  # SIGINT, unless it stopped by itself
    finally:
        stop(first)
        if second is not None:
            stop(second)
    summary = json.loads((b / "summary.json").read_text())
    assert summary["status"] == "error" and f"another graph flies in ROS_DOMAIN_ID {domain}" in summary["status_reason"]
    assert not (b / "ros" / "plant.log").exists()  # not one node of its own was started
    first_summary = json.loads((a / "summary.json").read_text())
    assert (first_code, first_summary["status"]) == (130, "interrupted")
    assert not graph_processes(str(a)) and not graph_processes(str(b))


LURKER = """
import rclpy, sys, time
rclpy.init()
nodes = [rclpy.create_node(n) for n in sys.argv[1:]]
print("up", flush=True)
time.sleep(120)
"""


def _fly_beside(tmp_path: Path, lurker_nodes: tuple[str, ...], kitetrack_profile: bool, *opts: str):
    """kite-fly in a domain where another process holds ROS nodes named ``lurker_nodes`` (with
    kite-fly's Fast DDS profile, as another run has, or with Fast DDS's defaults, as a hardware
    stack has); returns kite-fly's exit code, the summary and the domain."""
    from kite_sim.nodes import FASTDDS_PROFILE, FASTDDS_PROFILE_ENV

    domain = next_domain()
    env = ros_env(domain)
    env.pop(FASTDDS_PROFILE_ENV, None)
    if kitetrack_profile:
        env[FASTDDS_PROFILE_ENV] = str(FASTDDS_PROFILE)
    lurker = spawn([sys.executable, "-c", LURKER, *lurker_nodes], env, tmp_path / "lurker.log")
    try:
        _wait_for(lambda: b"up" in (tmp_path / "lurker.log").read_bytes(), 60.0, "the lurker's nodes", lurker)
        out = tmp_path / "run"
        proc = kite_fly(out, *opts, domain=domain)
        try:
            code = proc.wait(timeout=90.0)
        finally:
            stop(proc)
    finally:
        stop(lurker)
    assert not graph_processes(str(out))
    return code, json.loads((out / "summary.json").read_text()), domain


def test_a_domain_kite_fly_picked_itself_and_finds_taken_is_traded_for_the_next(tmp_path, monkeypatch, capsys):
    """Two runs without ROS_DOMAIN_ID that picked one domain: the second says so
    and flies in the next domain instead of refusing (a domain the user chose is never
    changed: test_two_runs_in_one_domain_...)."""
    import kite_sim.cli.fly as fly
    from kite_sim import ros_fly

    domain = next_domain()
    env = ros_env(domain)
    env[nodes.FASTDDS_PROFILE_ENV] = str(nodes.FASTDDS_PROFILE)
    lurker = spawn([sys.executable, "-c", LURKER, "kite_plant"], env, tmp_path / "lurker.log")
    try:
        _wait_for(lambda: b"up" in (tmp_path / "lurker.log").read_bytes(), 60.0, "the lurker's node", lurker)
        monkeypatch.setenv("ROS_DOMAIN_ID", "")  # unset for kite-fly; the run's own setting undone afterwards
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        monkeypatch.setenv(nodes.FASTDDS_PROFILE_ENV, str(nodes.FASTDDS_PROFILE))
        monkeypatch.setattr(ros_fly, "pick_domain_id", lambda: domain)
        out = tmp_path / "run"
        assert fly.main(["--no-plots", "--json", "--duration", "3", "--out", str(out)]) == 0
    finally:
        stop(lurker)
    summary = json.loads((out / "summary.json").read_text())
    following = summary["ros_domain_id"]
    assert summary["status"] == "completed" and following != domain and 1 <= following <= 101
    assert f"kite-fly: ROS_DOMAIN_ID {domain} is taken (1 node(s) kite_plant); trying {following}" in \
        capsys.readouterr().err
    assert not graph_processes(str(out))


def test_a_run_still_starting_in_the_domain_is_seen_by_its_kite_fly_node(tmp_path):
    """A run whose graph is still starting has no /clock yet, only kite-fly's own node: a second
    run sees that node and refuses. A lone viewer (kite_viz) is no graph and is not named."""
    code, summary, domain = _fly_beside(tmp_path, ("kite_fly", "kite_viz"), True, "--duration", "5")
    assert code == 1 and summary["status"] == "error"
    assert f"another graph flies in ROS_DOMAIN_ID {domain} (1 node(s) kite_fly before" in summary["status_reason"]
    assert not (tmp_path / "run" / "ros" / "plant.log").exists()


@contextlib.contextmanager
def _beside_another_graph(monkeypatch):
    """In a fresh domain: (an rclpy context for another graph's nodes, a function that makes
    kite-fly's own node, ``_Operator``); everything is shut down afterwards."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from kite_sim.ros_fly import _Operator

    domain = next_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    made: list[_Operator] = []

    def operator() -> _Operator:
        made.append(_Operator(1.0, 0.0))
        return made[-1]

    try:
        yield ctx, operator
    finally:
        for op in made:
            op.close()
        rclpy.try_shutdown(context=ctx)


def test_other_graph_names_every_node_and_clock_that_is_not_this_runs(monkeypatch):
    """kite-fly's check, in process: before its graph starts anything of a run's graph counts;
    once it flies, only what is beyond its own nodes, and never another kite_fly (a run that
    looks and will refuse)."""
    import rclpy
    from rosgraph_msgs.msg import Clock

    with _beside_another_graph(monkeypatch) as (ctx, make_operator):
        others = [rclpy.create_node(n, context=ctx)
                  for n in ("kite_fly", "kite_plant", "kite_controller", "kite_controller", "kite_viz")]
        others[1].create_publisher(Clock, "/clock", 1)
        # a stack in its own namespace has its own topics (-r __ns:=/kite1): not another graph
        others += [rclpy.create_node(n, namespace="/kite1", context=ctx) for n in ("kite_sensors", "kite_recorder")]
        operator = make_operator()
        before = "1 publisher(s) of /clock, 1 node(s) kite_fly, 2 node(s) kite_controller, 1 node(s) kite_plant"
        _wait_for(lambda: operator.spin(0.05) or ("/kite1" in {ns for _, ns in operator.node.get_node_names_and_namespaces()}
                                                  and operator.other_graph() == before), 30.0, "discovery")
        # a view counts for a run that records its topics (--viz)
        assert operator.other_graph(viz=True) == before + ", 1 node(s) kite_viz"
        ours = frozenset({"kite_recorder", "kite_controller", "kite_sensors", "kite_plant"})
        assert operator.other_graph(ours) == "2 node(s) kite_controller"
        assert operator.other_graph(ours - {"kite_controller"}) == "2 node(s) kite_controller"
        assert operator.other_graph(ours | {"kite_viz"}) == "2 node(s) kite_controller"  # a --viz run's own view
        for node in others[2:4]:
            node.destroy_node()
        _wait_for(lambda: operator.spin(0.05) or operator.other_graph(ours) == "", 30.0, "the controllers to leave")


def test_a_node_in_the_wall_clock_namespace_is_another_graph_unless_it_is_this_runs_controller(monkeypatch):
    """--wall-clock's controller lives in /hil: a stray /hil/kite_controller would have been
    activated by kite-fly and flown beside its own (a QA pass: both answered every set and the
    run said completed). Before a graph starts any /hil node counts; once a wall-clock run
    flies (its bridge among its nodes), one is its own."""
    import rclpy

    from kite_sim.ros_fly import BRIDGE_NODE

    with _beside_another_graph(monkeypatch) as (ctx, make_operator):
        stray = [rclpy.create_node("kite_controller", namespace=topics.HIL_NAMESPACE, context=ctx)]
        operator = make_operator()
        _wait_for(lambda: operator.spin(0.05) or operator.other_graph() == "1 node(s) in /hil", 30.0, "discovery")
        ours = frozenset({"kite_recorder", "kite_controller", "kite_sensors", "kite_plant", BRIDGE_NODE[2]})
        assert operator.other_graph(ours) == ""
        assert operator.other_graph(ours - {BRIDGE_NODE[2]}) == "1 node(s) in /hil"  # a run flying on sim time
        stray.append(rclpy.create_node("kite_controller", namespace=topics.HIL_NAMESPACE, context=ctx))
        _wait_for(lambda: operator.spin(0.05) or operator.other_graph(ours) == "2 node(s) in /hil", 30.0,
                  "the second")


def test_a_signal_during_the_domain_check_starts_no_node(tmp_path, monkeypatch, capsys):
    """Ctrl-C while kite-fly looks for another graph: nothing is flown, so not one node process
    is started only to be stopped (a review found they were) and the run directory goes."""
    import kite_sim.cli.fly as fly
    from kite_sim import ros_fly

    monkeypatch.setenv("ROS_DOMAIN_ID", str(next_domain()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv(nodes.FASTDDS_PROFILE_ENV, str(nodes.FASTDDS_PROFILE))

    def interrupted_check(self, wait_s, viz=False, until=lambda: False):
        os.kill(os.getpid(), signal.SIGINT)
        assert until()  # the handler has run: the check ends at once
        return ""

    def no_graph(*args, **kwargs):
        raise AssertionError("a node was started")

    monkeypatch.setattr(ros_fly._Operator, "other_graph_before_start", interrupted_check)
    monkeypatch.setattr(ros_fly, "_Graph", no_graph)
    before = signal.getsignal(signal.SIGINT)
    out = tmp_path / "run"
    assert fly.main(["--no-plots", "--duration", "5", "--out", str(out)]) == 130
    assert capsys.readouterr().err.strip().endswith(f"kite-fly: interrupted; nothing was flown; {out} removed")
    assert not out.exists() and signal.getsignal(signal.SIGINT) is before


def test_a_signal_while_the_graph_starts_leaves_the_directory_as_it_was(tmp_path, monkeypatch, capsys):
    """Ctrl-C after the nodes were started but before the plant had its start signal: nothing
    was flown, so the graph is stopped and what the run added goes (it had kept a summary
    ``interrupted`` and a bag of static topics, which refused the next try with the same --out).
    In a directory the user gave, what was there stays."""
    import kite_sim.cli.fly as fly
    from kite_sim import ros_fly

    monkeypatch.setenv("ROS_DOMAIN_ID", str(next_domain()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv(nodes.FASTDDS_PROFILE_ENV, str(nodes.FASTDDS_PROFILE))
    started = []

    def interrupted_start(self):  # the graph is up as far as the recorder: stop instead of starting it
        if self.recorder_ready and not started:
            started.append(True)
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(ros_fly._Operator, "maybe_send", interrupted_start)
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    assert fly.main(["--no-plots", "--duration", "5", "--out", str(out)]) == 130
    assert started
    assert capsys.readouterr().err.strip().endswith(f"kite-fly: interrupted; nothing was flown; {out} is as it was")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_signal_while_kite_fly_activates_the_wall_clock_controller_flies_nothing(tmp_path, monkeypatch, capsys):
    """--wall-clock: Ctrl-C while kite-fly configures and activates the controller (a QA pass:
    the activation went on and the start signal went out, so the kite flew a sample): no start
    signal goes out, nothing is flown, and the directory is left as it was."""
    import kite_sim.cli.fly as fly
    from kite_sim import ros_fly

    monkeypatch.setenv("ROS_DOMAIN_ID", str(next_domain()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv(nodes.FASTDDS_PROFILE_ENV, str(nodes.FASTDDS_PROFILE))
    activate = ros_fly._Operator.activate
    asked = []

    def interrupted_activation(self, node, timeout_s=5.0):
        asked.append(node)
        os.kill(os.getpid(), signal.SIGINT)  # arrives while the transitions are under way
        return activate(self, node, timeout_s)

    monkeypatch.setattr(ros_fly._Operator, "activate", interrupted_activation)
    out = tmp_path / "run"
    assert fly.main(["--no-plots", "--duration", "5", "--realtime", "--wall-clock", "--out", str(out)]) == 130
    assert asked == ["/hil/kite_controller"]
    assert capsys.readouterr().err.strip().endswith(f"kite-fly: interrupted; nothing was flown; {out} removed")
    assert not out.exists()


def test_a_hardware_controller_in_the_domain_stops_the_run(tmp_path):
    """A kite_controller of another stack (Fast DDS defaults: it announces itself every 3 s, so
    the check before the start may miss it) would answer this run's sensors: the run stops with
    an error naming it, before its start or while it flies."""
    code, summary, domain = _fly_beside(tmp_path, ("kite_controller",), False, "--duration", "3000")
    assert code == 1 and summary["status"] == "error"
    reason = summary["status_reason"]
    assert (f"another graph flies in ROS_DOMAIN_ID {domain} (1 node(s) kite_controller before" in reason
            or f"another graph shares ROS_DOMAIN_ID {domain} (2 node(s) kite_controller)" in reason), reason


def test_a_dead_nodes_log_is_summed_up_by_the_line_that_says_why():
    """The status reason of a node that died quotes its log: the exception of a traceback and
    where it was raised, else the last ERROR, else the last line, each without rclpy's
    "[LEVEL] [stamp] [node]: " (it quoted the last five lines, timestamps and all)."""
    from kite_sim.ros_fly import log_gist

    traceback = ("[INFO] [1798074238.407035575] [kite_plant]: kite-plant ready\n"
                 "Traceback (most recent call last):\n"
                 '  File "/x/plant_node.py", line 10, in run\n    step()\n'
                 '  File "/x/plant.py", line 99, in step\n    raise ValueError("bad")\n'
                 "ValueError: bad\n")
    assert log_gist(traceback) == 'ValueError: bad (File "/x/plant.py", line 99, in step)'
    errors = ("[INFO] [1.5] [kite_controller]: up\n[ERROR] [2.5] [kite_controller]: no measurement set for 2 s\n"
              "[INFO] [3.0] [kite_controller]: stopping\n")
    assert log_gist(errors) == "no measurement set for 2 s"
    assert log_gist("[INFO] [1.5] [kite_plant]: graph ready\n\n") == "graph ready"
    assert log_gist("kite-controller: error: parameter rate = 0 is out of range\n") == \
        "kite-controller: error: parameter rate = 0 is out of range"
    assert log_gist("") == "" and len(log_gist("x" * 1000)) == 300


def test_sigkill_to_the_plant_still_reports_how_far_the_run_got(tmp_path):
    """kite-plant killed mid-run writes no statistics: the summary says error, names the plant,
    and takes duration_s from the last truth sample in the bag instead of reporting 0."""
    out = tmp_path / "run"
    proc = kite_fly(out, "--duration", "3000")
    try:
        _wait_for(lambda: _started(out), 90.0, "the run to start", proc)
        time.sleep(2.0)
        os.kill(_node_pid(out, "kite_sim.nodes.plant_node"), signal.SIGKILL)
        code = proc.wait(timeout=60.0)
    finally:
        stop(proc)
    assert code == 1 and not graph_processes(str(out))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "error" and "kite-plant exited with code -9 (killed by SIGKILL)" in summary["status_reason"]
    assert summary["status_reason"].endswith("(see ros/plant.log)") and "[INFO]" not in summary["status_reason"]
    truth = [stamp_from_cdr(m.data) for m in read_messages(out / "bag", [topics.absolute(topics.SIM_TRUTH)])]
    assert truth and summary["duration_s"] >= max(truth) * 1e-9 > 1.0


def test_sigkill_to_the_recorder_leaves_every_message_older_than_a_second(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    out = tmp_path / "run"
    domain = next_domain()
    proc = kite_fly(out, "--duration", "3000", domain=domain)
    ctx = rclpy.Context()
    seen: list[tuple[float, int]] = []  # (wall, sim time) as /clock goes by
    node = None
    try:
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("sigkill_watch", context=ctx)
        node.create_subscription(Clock, topics.CLOCK, lambda d: seen.append((time.monotonic(), stamp_from_cdr(d))),
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        _wait_for(lambda: _started(out), 90.0, "the run to start", proc)
        # this process's node discovers the running graph in its own time (with Fast DDS's
        # defaults, when no earlier test set kitetrack's profile here, once > 2 s): the 3 s of
        # flight it watches start once it sees /clock
        _wait_for(lambda: ex.spin_once(timeout_sec=0.05) or bool(seen), 30.0, "the watcher to see /clock", proc)
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        recorder = _node_pid(out, "kite_sim.nodes.recorder")
        killed_at = time.monotonic()
        os.kill(recorder, signal.SIGKILL)
        code = proc.wait(timeout=60.0)  # kite-fly notices and stops the rest
    finally:
        stop(proc)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert code == 1 and not graph_processes(str(out))
    bag = out / "bag"
    assert not is_complete(bag)
    # every set released more than 1 s before the kill is on disk, in order, none missing
    old_enough = max(sim for wall, sim in seen if wall <= killed_at - 1.0)
    assert old_enough >= 2_000_000_000
    stamps = sorted(stamp_from_cdr(m.data) for m in read_messages(bag, ["/kite/position"]))
    expected = list(range(0, old_enough + 1, 100_000_000))
    assert stamps[: len(expected)] == expected
    steering = [m for m in read_messages(bag, ["/kite/steering"]) if m.log_time_ns <= old_enough]
    assert len(steering) == len(expected)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["bag_complete"] is False and summary["measurements"] >= len(expected)
    from kite_msgs_py.bag import recover

    assert recover(bag) >= len(stamps) and is_complete(tmp_path / "run" / "bag-recovered")


def test_default_placement_pins_the_serial_pairs_only_on_two_cpus(monkeypatch):
    """Exactly two CPUs allowed: plant + sensors (+ the INS adapter) on the first, controller + recorder (nice −5)
    + the view (nice +5) on the second; one or more than two: the scheduler places the nodes,
    recorder at −5, the view at +5; the environment variable overrides either."""
    from kite_sim import ros_fly

    monkeypatch.delenv(ros_fly.PLACEMENT_ENV, raising=False)
    monkeypatch.setattr(ros_fly.os, "sched_getaffinity", lambda pid: {3, 5})
    assert ros_fly.placement() == {"plant": ({3}, 0), "sensors": ({3}, 0), "adapter": ({3}, 0), "controller": ({5}, 0),
                                   "controller-fallback": ({5}, 0), "actuator-bridge": ({5}, 0),
                                   "recorder": ({5}, -5), "viz": ({5}, 5)}
    for cpus in ({0}, {0, 1, 2, 3}):
        monkeypatch.setattr(ros_fly.os, "sched_getaffinity", lambda pid, c=cpus: c)
        assert ros_fly.placement() == {"recorder": (None, -5), "viz": (None, 5)}
    monkeypatch.setenv(ros_fly.PLACEMENT_ENV, "none")
    assert ros_fly.placement() == {}


@pytest.mark.parametrize("name, value, message", [
    ("ROS_DOMAIN_ID", "abc", "ROS_DOMAIN_ID = 'abc' is out of range: must be an integer >= 0 and <= 232"),
    ("ROS_DOMAIN_ID", "300", "ROS_DOMAIN_ID = '300' is out of range: must be an integer >= 0 and <= 232"),
    ("KITETRACK_ROS_PLACEMENT", "plant=x", "KITETRACK_ROS_PLACEMENT: CPUs 'x' are not numbers joined by + or - "
                                           "(0+1, 0-3)"),
    ("KITETRACK_ROS_PLACEMENT", "recorder=1:high", "KITETRACK_ROS_PLACEMENT: 'recorder=1:high': the nice increment "
                                                   "'high' must be an integer >= -20 and <= 19"),
])
def test_a_bad_environment_is_one_line_before_the_run_directory(tmp_path, monkeypatch, capsys, name, value, message):
    """ROS_DOMAIN_ID or KITETRACK_ROS_PLACEMENT that int() refused had ended the ROS run in a
    traceback, its run directory half-written (a review)."""
    from kite_sim.cli import fly

    monkeypatch.setenv(name, value)
    assert fly.main(["--duration", "1", "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"kite-fly: {message}"]
    assert not (tmp_path / "run").exists()


def test_a_node_started_by_hand_takes_kitetracks_fast_dds_profile_unless_one_is_named(monkeypatch, capsys):
    """kite-fly points its graph at kite_sim/fastdds_profile.xml; the sim nodes, the recorder and
    kite-replay started by hand now do so themselves (with Fast DDS's defaults a by-hand graph
    took ~5 s to come up and the plant waited out its 1 s for acknowledgements; a QA pass),
    and a profile the environment names is kept."""
    from kite_sim.nodes import FASTDDS_PROFILE, FASTDDS_PROFILE_ENV, use_kitetrack_profile

    env: dict[str, str] = {}
    assert use_kitetrack_profile(env) and env == {FASTDDS_PROFILE_ENV: str(FASTDDS_PROFILE)}
    for named in ({FASTDDS_PROFILE_ENV: "/etc/mine.xml"}, {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"}):
        env = dict(named)
        assert not use_kitetrack_profile(env) and env == named
    # every node's main sets it before the middleware starts (here: before rclpy is initialised)
    import kite_sim.nodes as nodes

    for name in (FASTDDS_PROFILE_ENV, "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.setenv(name, "")  # unset for the node; undone afterwards
    seen = []
    monkeypatch.setattr(nodes, "init_rclpy", lambda argv, **kw: seen.append(os.environ[FASTDDS_PROFILE_ENV]) or "x")
    assert nodes.run_node("kite-probe", ["kite-probe"], lambda stop: None, "kite_probe") == 2
    assert seen == [str(FASTDDS_PROFILE)] and FASTDDS_PROFILE.is_file()
    capsys.readouterr()


@pytest.mark.parametrize("program, with_file", [(p, False) for p in ("kite-plant", "kite-sensors", "kite-record",
                                                                     "kite-viz", "kite-nav-adapter")]
                         + [("kite-sensors", True), ("kite-actuator-bridge", True)])
def test_rclpy_s_own_parameters_of_the_wrong_type_end_every_node_with_one_line(program, with_file, tmp_path):
    """A review: `-p use_sim_time:=maybe` ended kite-controller (and kite-clock-bridge) with one
    line, but the nodes made with automatically_declare_parameters_from_overrides declared it
    as the string it is, rclpy's time source only logged an error, and they ran on the wall
    clock. Now they end with status 2 and kitetrack's line last (after rclpy's log line)."""
    exe = shutil.which(program, path=str(Path(sys.executable).parent))
    files = []
    if with_file:  # (a review: then the parameters file's check had turned it into a traceback)
        (tmp_path / "p.yaml").write_text("/**:\n  ros__parameters: {}\n")
        files = ["--params-file", str(tmp_path / "p.yaml")]
    proc = subprocess.run([exe, "--ros-args", *files, "-p", "use_sim_time:=maybe"], env=ros_env(next_domain()),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines[-1] == (f"{program}: error: parameter use_sim_time = 'maybe' has the wrong type: expected a boolean "
                         "(true or false)")
    assert "Traceback" not in proc.stderr
