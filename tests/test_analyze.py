"""kite-analyze: the figures of a run recomputed from its bag alone."""

from __future__ import annotations

import json
import math
import shutil

import pytest

from kite_sim.cli.analyze import analyze, main
from kite_sim.rundir import run_to_directory
from kite_sim.runner import RunSettings, SimulationConfig
from kite_sim.sensors import SensorConfig


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("analyze") / "run"
    cfg = SimulationConfig(settings=RunSettings(duration=40.0), sensors=SensorConfig(latency=0.13))
    summary = run_to_directory(cfg, out, plots=False)
    summary.pop("_loop")
    return out, summary


def test_bag_alone_reproduces_the_run_summary(run):
    out, summary = run
    again = analyze(out)
    for key in ("mean_tracking_error", "max_tracking_error", "mean_cross_track_error", "max_cross_track_error",
                "settle_s", "cycles", "steering_rms", "steering_max_abs"):
        assert again[key] == summary[key], key
    # in calm air the kite flies on the reference point it is paired with, so the distance to
    # the curve is at most the paired one (and close to it)
    assert 0.5 * summary["mean_tracking_error"] < summary["mean_cross_track_error"] <= summary["mean_tracking_error"]
    # 401 samples in [0, 40] s; the last two are still in the 130 ms FIFO when the run ends
    assert again["measurements"] == summary["measurements"] == 399
    # the sim time of the run from its truth samples, as kite-fly reports it (not 39.8 s of answers)
    assert again["duration_s"] == summary["duration_s"] == 40.0 and again["duration_source"] == "sim/truth"


def test_a_bare_bag_without_config_gets_the_same_figures(run, tmp_path):
    out, summary = run
    bare = tmp_path / "flight"
    shutil.copytree(out / "bag", bare)
    again = analyze(bare)
    assert again["config"] is None
    assert again["mean_tracking_error"] == summary["mean_tracking_error"]


def test_latency_seen_is_the_configured_latency(run):
    out, _ = run
    again = analyze(out)
    lat = again["measurement_latency_ms"]
    assert lat["median"] == lat["max"] == pytest.approx(130.0, abs=1e-9)


def test_cli_json_and_plots(run, tmp_path, capsys):
    out, summary = run
    assert main([str(out), "--json", "--plots", str(tmp_path / "plots")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["mean_tracking_error"] == summary["mean_tracking_error"]
    assert (tmp_path / "plots" / "trajectory.png").exists()
    assert main([str(tmp_path / "nothing-here")]) == 2


def test_a_bag_of_measurements_only_gets_its_trajectory_and_says_why_no_j(run, tmp_path):
    # e.g. a hardware bag recorded before any controller flew
    from kite_msgs_py import topics
    from kite_msgs_py.bag import BagWriter, read_messages

    out, summary = run
    keep = {topics.absolute(t) for t in topics.MEASUREMENT_TOPICS}
    with BagWriter(tmp_path / "meas") as w:
        for m in read_messages(out / "bag"):
            if m.topic in keep:
                w.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns, m.msgtype)
    result = analyze(tmp_path / "meas", plots_dir=tmp_path / "plots")
    assert result["measurement_sets_recorded"] == summary["measurements"] == 399
    assert result.get("mean_tracking_error") is None and "no controller answers" in result["note"]
    assert result["plots"] == ["trajectory.png"] and (tmp_path / "plots" / "trajectory.png").stat().st_size > 1000
    assert result["duration_s"] == pytest.approx(39.8, abs=1e-9)


def test_held_answers_are_counted_from_the_bag_as_the_run_counted_them(tmp_path):
    """A kite started at rest: the first set has |γ̇| = 0, so the law holds its command
    (path_speed_zero) and says so in the answer's telemetry (command_held = 1); the bag's
    count is the run's, exactly, and every other answer is not held."""
    cfg = SimulationConfig(settings=RunSettings(duration=3.0, initial_speed=0.0))
    summary = run_to_directory(cfg, tmp_path / "run", plots=False)
    loop = summary.pop("_loop")
    assert loop.record.status[0] == "path_speed_zero" and set(loop.record.status[1:]) == {"ok"}
    assert summary["held_commands"] == 1
    again = analyze(tmp_path / "run")
    assert again["held_commands"] == 1
    held = [t["command_held"] for t in loop.record.tracking]
    assert held == [1.0] + [0.0] * (len(held) - 1)


def test_j_has_no_window_when_the_run_settles_at_its_last_sample():
    """J of (5.2) over [settle, end]: a run that completes its first figure eight at its last
    answer has an empty window, so J, the maxima and the steering statistics are None (not the
    error of that one sample), as the cross-track J already was."""
    import numpy as np

    from kite_controller.reference import FigureEight
    from kite_sim.analysis import tracking_summary

    curve = FigureEight()
    s = np.linspace(0.0, curve.length, 11)  # the last sample completes the lap
    gamma = np.array([curve.gamma(x) for x in s])
    t = np.arange(11) * 0.1
    out = tracking_summary(t, gamma, gamma + 1e-3, s, np.zeros(11), curve.length, curve=curve)
    assert out["settle_s"] == pytest.approx(1.0) and out["cycles"] == 0.0
    for key in ("mean_tracking_error", "max_tracking_error", "mean_cross_track_error", "steering_rms",
                "steering_max_abs"):
        assert out[key] is None, key
    s2 = np.append(s, curve.length + 0.05)  # one sample more: a window of 0.1 s
    gamma2 = np.vstack([gamma, curve.gamma(s2[-1])])
    out = tracking_summary(np.append(t, 1.1), gamma2, gamma2 + 1e-3, s2, np.zeros(12), curve.length)
    assert out["mean_tracking_error"] == pytest.approx(math.sqrt(3e-6), rel=1e-9)


def test_worst_diagnostic_level_leaves_out_the_stale_start_up():
    """This stack's nodes report STALE while they wait for the graph (the recorder, the
    sensors): such a node that reports OK after is worst OK; STALE after it had started counts,
    a node only ever STALE stays so, and another node's STALE counts from the first report (a
    bag recorded mid-flight)."""
    from types import SimpleNamespace

    from kite_msgs_py import diagnostics as dg
    from kite_sim.bagrun import diagnostics_from_bag

    def arr(name, level):  # one DiagnosticArray's statuses, as read_bag decodes them
        return [dg.status_to_dict(dg.status(name, level, "m", {}))]

    seq = [arr("recorder", dg.STALE), arr("recorder", dg.OK), arr("sensors", dg.STALE), arr("sensors", dg.OK),
           arr("sensors", dg.STALE), arr("sensors", dg.OK), arr("viz", dg.STALE), arr("plant", dg.STALE),
           arr("plant", dg.WARN), arr("plant", dg.OK), arr("gps", dg.STALE), arr("gps", dg.OK)]
    got = diagnostics_from_bag(SimpleNamespace(diagnostics=[(k, a) for k, a in enumerate(seq)]))
    assert {n.removeprefix("kitetrack/"): (d["level"], d["worst"]) for n, d in got.items()} == {
        "recorder": ("OK", "OK"), "sensors": ("OK", "STALE"), "viz": ("STALE", "STALE"), "plant": ("OK", "WARN"),
        "gps": ("OK", "STALE")}
    assert got["kitetrack/plant"]["warn_reports"] == 1 and "started" not in got["kitetrack/recorder"]


def test_summaries_are_strict_json_and_steering_statistics_skip_foreign_non_finite_commands():
    """A NaN or inf on kite/steering in a bag (a foreign publisher; the plant refuses it) leaves
    the steering statistics those of the finite commands, and a summary is written with null
    where a value is not finite, never the NaN a strict JSON parser refuses."""
    import numpy as np

    from kite_sim.analysis import tracking_summary
    from kite_sim.rundir import json_safe, summary_json

    t = np.arange(0.0, 10.0, 0.1)
    gamma = np.tile([1.0, 0.0, 0.0], (t.size, 1))
    s_c = np.linspace(0.0, 3.0, t.size)
    u = 0.01 * np.sin(t)
    clean = tracking_summary(t, gamma, gamma, s_c, u, 4.0 / 3.0)
    dirty = u.copy()
    dirty[[70, 71, 90]] = [np.nan, np.inf, -np.inf]
    got = tracking_summary(t, gamma, gamma, s_c, dirty, 4.0 / 3.0)
    finite = np.delete(np.arange(t.size), [70, 71, 90])
    window = finite[t[finite] >= clean["settle_s"]]
    assert got["steering_max_abs"] == float(np.max(np.abs(u[window])))
    assert got["steering_rms"] == float(np.sqrt(np.mean(u[window] ** 2)))
    assert got["steering_rate_max_abs"] == float(np.max(np.abs(np.diff(u[window]) / np.diff(t[window]))))
    assert json_safe({"a": float("nan"), "b": [np.float64("inf"), 1.5], "c": "x"}) == {"a": None, "b": [None, 1.5],
                                                                                        "c": "x"}
    assert json.loads(summary_json({"steering_rms": float("nan")})) == {"steering_rms": None}


def test_steering_the_plant_would_refuse_is_left_out_of_a_bag_s_figures(tmp_path):
    """kite/steering messages that were never flown are left out of the commands and counted,
    and the summary says how many (a foreign publisher on a live graph): a non-finite one in
    any bag, and in a simulated run's bag also one beyond the simulated plant's ±0.5 rad (a
    hardware kite may take more)."""
    from std_msgs.msg import Float64

    from kite_msgs_py import bag, topics
    from kite_sim.bagrun import read_bag, summary_from_bag

    with bag.BagWriter(tmp_path / "b") as w:
        for k, u in enumerate((0.01, float("nan"), 1e308, -0.6, -0.01, float("inf"))):
            w.write(topics.STEERING, bag.serialize(Float64(data=u)), k * 100_000_000)
    c = read_bag(tmp_path / "b")
    assert [u for _, u in c.steering] == [0.01, 1e308, -0.6, -0.01] and c.counts["steering_refused"] == 2
    c = read_bag(tmp_path / "b", simulated=True)
    assert [u for _, u in c.steering] == [0.01, -0.01] and c.counts["steering_refused"] == 4
    assert summary_from_bag(tmp_path / "b")[0]["steering_refused_in_bag"] == 2


def test_a_foreign_non_finite_position_is_no_place_to_measure_at_and_bad_times_are_refused(tmp_path):
    """A foreign NaN on kite/position (a live graph's stray publisher) is left out of the
    bag's positions and counted, so it cannot blank J, and so is a position at the ground
    station (0, 0, 0), which has no direction (it made J NaN; a review); and a bag refuses a
    time MCAP cannot store (a negative /clock reached the recorder, and its chunk then could
    not be written)."""
    from geometry_msgs.msg import PointStamped

    from kite_msgs_py import bag, conversions, topics
    from kite_sim.bagrun import read_bag

    with bag.BagWriter(tmp_path / "b") as w:
        for k, x in enumerate((float("nan"), 300.0, float("inf"), 0.0)):
            msg = PointStamped()
            msg.header.stamp = conversions.time_from_ns(k * 100_000_000)
            msg.point.x = x
            w.write(topics.POSITION, bag.serialize(msg), k * 100_000_000)
        for t in (-1, 2**64):
            with pytest.raises(ValueError, match=r"log_time_ns = .* is out of range: must be >= 0 and < 2\*\*64"):
                w.write(topics.POSITION, bag.serialize(PointStamped()), t)
    c = read_bag(tmp_path / "b")
    assert list(c.positions) == [100_000_000] and c.counts["positions_nonfinite"] == 2
    assert c.counts["positions_at_origin"] == 1
    assert bag.is_complete(tmp_path / "b")


def test_types_spelled_without_msg_are_read_and_foreign_types_are_counted_and_said(tmp_path, capsys):
    """CDR under a schema named ``geometry_msgs/PointStamped`` (as some tools name ROS 2 types)
    is the contract's PointStamped; a PoseStamped on kite/position, or a ROS 1 encoding under
    the short name, is not decoded: counted, left out, and kite-analyze says so on stderr."""
    from mcap.writer import Writer

    from kite_msgs_py import cdr, topics
    from kite_sim.bagrun import read_bag
    from kite_sim.cli import analyze

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        short = w.register_schema("geometry_msgs/PointStamped", "ros2msg", b"")
        pose = w.register_schema("geometry_msgs/msg/PoseStamped", "ros2msg", b"")
        ros1 = w.register_schema("geometry_msgs/PointStamped", "ros1msg", b"")
        channels = [w.register_channel("/" + topics.POSITION, "cdr", short),
                    w.register_channel("/" + topics.POSITION, "cdr", pose),
                    w.register_channel("/" + topics.POSITION, "ros1", ros1)]
        for k in range(3):
            t = (k + 1) * 100_000_000
            for channel in channels:
                w.add_message(channel, log_time=t, publish_time=t, data=cdr.cdr_point_stamped(t, (300.0, 0.0, 10.0 * k)))
        w.finish()
    c = read_bag(path)
    assert sorted(c.positions) == [100_000_000, 200_000_000, 300_000_000]
    assert c.positions[300_000_000][1].tolist() == [300.0, 0.0, 20.0]
    assert c.counts[topics.POSITION] == 9 and c.counts["undecodable"] == 6
    assert analyze.main([str(path), "--json"]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if "could not be decoded" in line]
    assert len(said) == 1 and said[0].startswith("kite-analyze: warning: 6 messages of") and "left out" in said[0]
    # which topic and type (a review: the warning named neither)
    assert ("3 on /kite/position of type geometry_msgs/msg/PoseStamped, the contract's is "
            "geometry_msgs/msg/PointStamped") in said[0]
    assert "3 on /kite/position of type geometry_msgs/PointStamped" in said[0]  # the ROS 1 encoding's


def test_damaged_empty_and_unwritable_inputs_are_refused_in_one_line(run, tmp_path, capsys):
    """A bag with a damaged record, one cut off before its first chunk, and a --plots path
    that cannot be a directory: exit status 2 and one line naming the file; the run's .mcap
    file itself is analysed with the run's config, as its bag directory is."""
    from kite_msgs_py.bag import mcap_files

    out, summary = run
    mcap = mcap_files(out / "bag")[0]
    data = bytearray(mcap.read_bytes())
    damaged = bytearray(data)
    damaged[data.rfind(b"geometry_msgs/msg/PointStamped")] = 0xFF  # a schema name in the summary: no UTF-8
    for name, content in (("damaged", damaged), ("cut", data[:100])):
        (tmp_path / name).mkdir()
        (tmp_path / name / "bag_0.mcap").write_bytes(bytes(content))
    assert main([str(tmp_path / "damaged")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"kite-analyze: {tmp_path / 'damaged' / 'bag_0.mcap'} is damaged: ")
    assert main([str(tmp_path / "cut")]) == 2
    assert capsys.readouterr().err.strip() == (f"kite-analyze: {tmp_path / 'cut'} holds no message that can be read "
                                               "(cut off before its first complete chunk?)")
    (tmp_path / "file").write_text("")
    assert main([str(out), "--plots", str(tmp_path / "file" / "plots")]) == 2
    assert capsys.readouterr().err.strip() == (f"kite-analyze: --plots {tmp_path / 'file' / 'plots'}: cannot make "
                                               "the directory (Not a directory)")
    again = analyze(mcap)
    assert again["config"] == str(out / "config.yaml")
    assert again["duration_s"] == summary["duration_s"]
    assert again["mean_cross_track_error"] == summary["mean_cross_track_error"]


def test_the_sim_time_of_a_bag_is_its_last_truth_stamp_in_seconds_exactly(tmp_path):
    """30 s of sim time is 30.0 as kite-fly reports it (ns / 1e9), not 30.000000000000004
    (ns * 1e-9)."""
    cfg = SimulationConfig(settings=RunSettings(duration=30.0))
    summary = run_to_directory(cfg, tmp_path / "run", plots=False)
    assert summary["duration_s"] == analyze(tmp_path / "run")["duration_s"] == 30.0


def test_a_kite_under_a_namespace_is_found_and_several_are_told_apart(run, tmp_path, capsys):
    """A bag recorded under /kite1 (one namespace per kite, as on hardware) gives the figures
    of the same bag at the root; with a second kite under /kite2 kite-analyze asks for
    --namespace in one line and analyses the one chosen."""
    from kite_msgs_py import bag, topics
    from kite_msgs_py.bag import read_messages

    out, summary = run
    for name, kites in (("one", ("/kite1",)), ("two", ("/kite1", "/kite2"))):
        with bag.BagWriter(tmp_path / name, flush_interval_s=None) as w:
            for m in read_messages(out / "bag"):
                rel = topics.split_namespace(m.topic)[1]
                for ns in kites:
                    w.write(m.topic if m.topic == topics.DIAGNOSTICS else ns + "/" + rel, m.data, m.log_time_ns,
                            m.publish_time_ns, msgtype=m.msgtype)
    bare = analyze(out / "bag")
    one = analyze(tmp_path / "one")
    assert one["namespace"] == "/kite1" and one["measurement_sets_recorded"] == bare["measurement_sets_recorded"] > 0
    for key in ("mean_tracking_error", "max_tracking_error", "settle_s", "steering_rms"):
        assert one[key] == bare[key], key
    assert main([str(tmp_path / "two")]) == 2
    assert capsys.readouterr().err.strip() == (f"kite-analyze: {tmp_path / 'two'}: the bag holds several kites (/kite1, "
                                               "/kite2); choose one with --namespace")
    assert analyze(tmp_path / "two", namespace="kite2")["mean_tracking_error"] == bare["mean_tracking_error"]
    assert main([str(tmp_path / "two"), "--namespace", "/kite3"]) == 2
    assert "no kite/position under namespace '/kite3' (the bag has /kite1, /kite2)" in capsys.readouterr().err


def test_a_complete_bag_without_a_flight_says_so_and_names_its_topics(tmp_path, capsys):
    """A complete bag of the view's topics only (kite-viz --bag writes one) has no flight to
    analyse: one line saying so and naming what it has, not "cut off before its first
    complete chunk?" (which a bag closed cleanly is not; a QA pass)."""
    from rclpy.serialization import serialize_message

    from kite_msgs_py import bag, topics
    from kite_msgs_py.bag import message_class

    view = tmp_path / "view"
    topic = topics.absolute(topics.VIZ_REFERENCE_PATH)
    msgtype = topics.VIZ_TYPES[topics.VIZ_REFERENCE_PATH]
    with bag.BagWriter(view, flush_interval_s=None) as w:
        w.write(topic, serialize_message(message_class(msgtype)()), 1, 1, msgtype=msgtype)
    assert main([str(view)]) == 2
    assert capsys.readouterr().err.strip() == (f"kite-analyze: {view} holds no message on the topics a flight is "
                                               f"analysed from (kite/position, kite/steering, ...): it has {topic}")


def test_a_reader_that_stops_early_gets_no_traceback_and_a_failed_analysis_leaves_no_plots_dir(run, tmp_path,
                                                                                              capsys):
    """`kite-analyze RUN | head -1`: the table's first line, exit 0 and nothing on stderr (it
    ended with a BrokenPipeError traceback); --plots DIR made for an analysis that fails is
    removed again, and a config.yaml the configs refuse is named."""
    import subprocess
    import sys

    out, _ = run
    proc = subprocess.Popen([sys.executable, "-m", "kite_sim.cli.analyze", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader has gone before the table is written: EPIPE
    assert proc.wait(timeout=60) == 0 and proc.stderr.read() == b""  # (J is defined: no note either)
    assert main([str(tmp_path), "--plots", str(tmp_path / "plots")]) == 2
    assert not (tmp_path / "plots").exists()
    capsys.readouterr()
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    (bad / "config.yaml").write_text("simulation:\n  duration: -1\n")
    assert main([str(bad)]) == 2
    assert capsys.readouterr().err.strip().startswith(f"kite-analyze: {bad / 'config.yaml'}: simulation.duration = -1")


def test_a_bag_shorter_than_settling_gets_the_note_kite_fly_gives(tmp_path, capsys):
    """J is None when the bag ends before the first full figure eight: kite-analyze says why on
    stderr, as kite-fly does for the run."""
    run_to_directory(SimulationConfig(settings=RunSettings(duration=10.0)), tmp_path / "short", plots=False)
    assert main([str(tmp_path / "short")]) == 0
    assert capsys.readouterr().err.strip() == (
        "kite-analyze: note: J is undefined: the bag ends before the first full figure eight was completed "
        "(settling, settle_s) or right at it, or holds no reference, so J of (5.2) has no window")


def test_the_table_shows_what_the_ins_adapter_made_and_dropped():
    """A --ins run's or an INS-flown hardware bag's adapter counts are in the text output too,
    not only in --json: sets of odometry, the drops by reason and the measured wind."""
    from kite_sim.cli.analyze import _table

    adapter = {"sets": 598, "odometry": 1201, "decimated": 600, "no_imu": 2, "no_wind": 0, "invalid": 1,
               "out_of_order": 0, "overflow": 0, "wind_from_measured_deg": 272.2, "wind_azimuth_deg": -2.2}
    row = next(line for line in _table({"nav_adapter": adapter}).splitlines() if "INS adapter" in line)
    assert row.split("(last status)", 1)[1].strip() == ("598 sets of 1201 odometry messages (600 decimated); dropped: no_imu 2, "
                                     "invalid 1; mean wind from 272.2 deg (azimuth -2.2 deg)")
    row = next(line for line in _table({"nav_adapter": {"sets": 5, "odometry": 5}}).splitlines() if "INS" in line)
    assert row.endswith("5 sets of 5 odometry messages; dropped: none")
    assert "INS adapter" not in _table({})


def test_plots_asked_of_a_bag_without_positions_leave_no_empty_directory(tmp_path, capsys):
    """A bag with the controller's commands but no kite/position (a recording of the actuator
    side only) is analysed, but has nothing to draw: --plots says so and leaves no empty
    directory behind (a docs audit found one)."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    from kite_msgs_py import bag, topics

    recording = tmp_path / "steering_only"
    topic = topics.absolute(topics.STEERING)
    with bag.BagWriter(recording, flush_interval_s=None) as w:
        for k in range(3):
            w.write(topic, serialize_message(Float64(data=0.001 * k)), k + 1, k + 1,
                    msgtype=topics.message_type(topics.STEERING))
    plots = tmp_path / "out" / "plots"
    assert main([str(recording), "--plots", str(plots)]) == 0
    assert not (tmp_path / "out").exists()
    assert capsys.readouterr().err.strip().endswith(
        f"kite-analyze: note: no plots in {plots}: the bag holds no kite/position to draw")


def test_a_bag_logged_on_the_wall_clock_pairs_each_answer_with_its_own_command(run, tmp_path):
    """kite-record without --sim-time (a hardware flight) logs each message when it arrives, so
    a set's command and its reference never share a log time: every answer had been lost
    ("no controller answers"; a review). Here the run's bag is logged as on the wall clock: an
    epoch offset, each command 20 µs before its reference, every seventh 15 µs after it (the
    two writers' samples arriving the other way round), and on every fifth set a watchdog's
    command 40 ms before the answer; the figures are the sim-time bag's."""
    from kite_msgs_py import bag, topics
    from kite_msgs_py.bag import read_messages
    from kite_msgs_py.cdr import cdr_float64

    out, _ = run
    epoch = 1_767_225_600_000_000_000
    with bag.BagWriter(tmp_path / "wall", flush_interval_s=None) as w:
        k = 0
        for m in read_messages(out / "bag"):
            t = epoch + m.log_time_ns
            if m.topic == topics.absolute(topics.STEERING):
                k += 1
                if k % 5 == 0:
                    w.write(m.topic, cdr_float64(0.0123), t - 40_000_000, msgtype=m.msgtype)
                t += 15_000 if k % 7 == 0 else -20_000
            elif m.topic == topics.absolute(topics.TRACKING):
                t += 30_000
            w.write(m.topic, m.data, t, msgtype=m.msgtype)
    sim, wall = analyze(out / "bag"), analyze(tmp_path / "wall")
    assert wall["measurements"] == sim["measurements"] == 399
    for key in ("mean_tracking_error", "max_tracking_error", "settle_s", "cycles", "steering_rms", "steering_max_abs",
                "settle_after_first_answer_s"):
        assert wall[key] == sim[key], key


def test_a_settling_time_on_wall_clock_stamps_is_shown_whole_and_from_the_first_answer():
    """A hardware bag's stamps are the wall clock's: "settled at 1.76723e+09" hid the seconds
    that matter (a review); a sim-time bag's row is its stamp as before."""
    from kite_sim.cli.analyze import _table

    def row(summary):
        return next(line for line in _table(summary).splitlines() if "settled at" in line).split(None, 3)[-1]

    assert row({"settle_s": 1767225622.1, "settle_after_first_answer_s": 22.1}) == \
        "1767225622.100 (stamp; 22.1 after the first set answered)"
    assert row({"settle_s": 22.1, "settle_after_first_answer_s": 22.0}) == "22.1"
    assert row({"settle_s": None}) == "None"


def test_a_kite_s_figures_take_only_its_own_nodes_diagnostics(tmp_path):
    """/diagnostics is absolute, so a recorder under /kite1 hears the other kites' nodes too,
    each status named as its own (kitetrack/controller): a kite's summary took whichever
    reported last (a review). Statuses are told apart by hardware_id, the node's fully
    qualified name; a foreign hardware_id (a driver's own) is kept."""
    from kite_msgs_py import bag, diagnostics as dg, topics
    from kite_sim.bagrun import diagnostics_from_bag, read_bag

    def status(ns, held, level):
        return dg.status("controller", level, f"{ns} controller", {"sets_held": held},
                         hardware_id=f"{ns}/kite_controller")

    with bag.BagWriter(tmp_path / "b", flush_interval_s=None) as w:
        w.write_message(topics.DIAGNOSTICS, dg.array(1, [status("/kite1", 0, dg.OK)]), 1)
        w.write_message(topics.DIAGNOSTICS, dg.array(2, [status("/kite2", 57, dg.ERROR),
                                                           dg.status("gps", dg.OK, "", {}, hardware_id="ublox-7")]), 2)
        w.write_message(topics.DIAGNOSTICS, dg.array(3, [status("/kite1/hil", 1, dg.WARN)]), 3)
    kite1 = diagnostics_from_bag(read_bag(tmp_path / "b", "/kite1"))
    assert kite1["kitetrack/controller"]["message"] == "/kite1/hil controller"  # its own, the newest
    assert kite1["kitetrack/controller"]["worst"] == "WARN" and "kitetrack/gps" in kite1
    kite2 = diagnostics_from_bag(read_bag(tmp_path / "b", "kite2"))
    assert kite2["kitetrack/controller"]["values"]["sets_held"] == "57"
    every = diagnostics_from_bag(read_bag(tmp_path / "b"))  # the root kite's: everything is under /
    assert every["kitetrack/controller"]["worst"] == "ERROR"


def test_a_lost_command_in_a_fast_wall_clock_bag_leaves_its_answer_unpaired_not_the_rest_shifted():
    """At 200 Hz the 50-ms pairing window spans ten sets: with one command lost, its reference
    took the next set's command and every later one the one after its own (a review). The
    window is at most half the references' median interval."""
    import numpy as np

    from kite_sim.bagrun import BagContents, _pair_steering

    period, c = 5_000_000, BagContents()
    for k in range(10):
        t = 1_767_000_000_000_000_000 + k * period
        if k != 3:  # the command of set 3 is lost
            c.steering.append((t - 20_000, float(k)))
        c.references.append((t, 1000 + k, np.zeros(3)))
    assert {s - 1000: u for s, u in _pair_steering(c).items()} == {k: float(k) for k in range(10) if k != 3}


def test_a_driver_s_status_is_kept_whatever_its_hardware_id_and_absurd_positions_are_no_place(tmp_path):
    """A driver's hardware_id may be a device path (/dev/ttyACM0): only kitetrack's statuses,
    whose hardware_id is their node's name, are told apart by namespace (a review). A position
    whose length underflows to 0 or overflows is no place on the sphere either."""
    from geometry_msgs.msg import PointStamped

    from kite_msgs_py import bag, conversions, diagnostics as dg, topics
    from kite_sim.bagrun import diagnostics_from_bag, read_bag

    with bag.BagWriter(tmp_path / "b", flush_interval_s=None) as w:
        gps = dg.status("gps", dg.OK, "", {}, hardware_id="/dev/ttyACM0")
        gps.name = "ublox_gps"  # a driver's own status name
        w.write_message(topics.DIAGNOSTICS, dg.array(1, [gps]), 1)
        for k, x in enumerate((1e-200, 1e200, 300.0)):
            msg = PointStamped()
            msg.header.stamp = conversions.time_from_ns(k)
            msg.point.x = msg.point.y = x
            w.write(topics.absolute(topics.POSITION, "/kite1"), bag.serialize(msg), k + 10,
                    msgtype="geometry_msgs/msg/PointStamped")
    c = read_bag(tmp_path / "b", "/kite1")
    assert "ublox_gps" in diagnostics_from_bag(c)
    assert list(c.positions) == [2] and (c.counts["positions_at_origin"], c.counts["positions_nonfinite"]) == (1, 1)


def test_a_bag_short_of_answered_sets_is_told_as_one_short_of_truth_samples():
    """kite-fly compared only sim/truth with the plant's count: a recorder that fell behind lost
    one instant's position, command and reference while sim/truth was whole, and nothing said
    so (an 8-s stall of the recorder's thread, this session). Both shortfalls are told."""
    from types import SimpleNamespace

    from kite_sim.ros_fly import bag_shortfall

    whole = SimpleNamespace(truth_time=[0.0] * 6001, stamp_ns=list(range(6001)))
    stats = {"samples": 6001, "answers": 6001}
    assert bag_shortfall(stats, whole) == {}
    short = SimpleNamespace(truth_time=[0.0] * 6001, stamp_ns=list(range(6000)))
    assert bag_shortfall(stats, short) == {"bag_missing_answers": (1, (
        "the bag holds 6000 of the 6001 answered sets whole (position, command and reference; the recorder fell "
        "behind or stopped)"))}
    both = SimpleNamespace(truth_time=[0.0] * 5000, stamp_ns=list(range(4990)))
    assert {k: v[0] for k, v in bag_shortfall(stats, both).items()} == {"bag_missing_samples": 1001,
                                                                      "bag_missing_answers": 1011}
    assert bag_shortfall({}, short) == {}  # a plant that wrote no statistics: nothing to compare with


def _lap_record(segments, rate=10.0, lap_s=20.0, length=4.0 / 3.0):
    """(times, gamma, reference, s_c, steering) of answers in ``segments`` = [(t0, t1, s_start,
    error)]: s_c advancing a lap per ``lap_s`` from ``s_start``, γ at ``error`` from γ_t."""
    import numpy as np

    t, s, e = [], [], []
    for t0, t1, s0, err in segments:
        ts = np.arange(round((t1 - t0) * rate) + 1) / rate + t0
        t.append(ts)
        s.append(s0 + (ts - t0) * length / lap_s)
        e.append(np.full(ts.size, err))
    t, s, e = (np.concatenate(x) for x in (t, s, e))
    ref = np.tile([1.0, 0.0, 0.0], (t.size, 1))
    gamma = np.stack([np.sqrt(1.0 - e * e), e, np.zeros_like(e)], axis=1)
    return t, gamma, ref, s, np.zeros_like(t)


def test_j_leaves_out_the_gaps_and_cycles_the_restarts_of_s_c():
    """A review of hardware-like bags: a 20-s hand-over to the pilot was averaged into J as a
    straight line between the answers on either side, and a controller activated again (its s_c
    starting again in [0, L)) took the figure eights flown before from ``cycles``."""
    from kite_sim.analysis import tracking_summary

    L = 4.0 / 3.0
    # the controller flies 0-40 s (2 laps) at error 0.001, the pilot 40-60 s, the controller
    # again 60-100 s (s_c from 0.1, 2 laps) at error 0.003
    t, g, r, s, u = _lap_record([(0.0, 40.0, 0.0, 0.001), (60.0, 100.0, 0.1, 0.003)])
    out = tracking_summary(t, g, r, s, u, L, gap_s=0.5)
    assert out["settle_s"] == pytest.approx(20.0)
    assert out["cycles"] == pytest.approx(3.0)  # 4 laps flown under control, less the first
    assert out["tracking_gaps_s"] == pytest.approx(20.0)
    assert out["mean_tracking_error"] == pytest.approx((20.0 * 0.001 + 40.0 * 0.003) / 60.0, rel=1e-5)  # (chord ≈ e)
    # one stretch: J and cycles exactly as the plain time average and s_c's advance
    t, g, r, s, u = _lap_record([(0.0, 60.0, 0.2, 0.002)])
    out = tracking_summary(t, g, r, s, u, L, gap_s=0.5)
    assert out["tracking_gaps_s"] == 0.0 and out["cycles"] == pytest.approx(2.0)
    assert out["mean_tracking_error"] == pytest.approx(0.002, rel=1e-5)
    # a gap shorter than 3 sampling intervals is no gap (1-Hz sensors: 1 s apart, none left out)
    t, g, r, s, u = _lap_record([(0.0, 60.0, 0.0, 0.002)], rate=1.0)
    assert tracking_summary(t, g, r, s, u, L, gap_s=0.5)["tracking_gaps_s"] == 0.0


def test_a_config_beside_a_bag_is_not_the_bag_s_unless_asked(run, tmp_path, capsys):
    """A review: a config.yaml in a bag's parent directory (a hardware team's parameters file,
    another run's config) was always taken for the bag's: it refused the bag, or analysed a
    hardware bag as simulated. A run directory's own config only; --config and --no-config
    choose."""
    out, summary = run
    flights = tmp_path / "flights"
    shutil.copytree(out / "bag", flights / "kite1-0101")
    (flights / "config.yaml").write_text("kite_controller:\n  ros__parameters: {rate: 10.0}\n")
    assert analyze(flights / "kite1-0101")["config"] is None
    assert main([str(flights / "kite1-0101"), "--json"]) == 0
    used = analyze(flights / "kite1-0101", config_path=out / "config.yaml")
    assert used["config"] == str(out / "config.yaml")
    assert used["mean_cross_track_error"] == summary["mean_cross_track_error"]
    assert analyze(out / "bag")["config"] == str(out / "config.yaml")  # RUN/bag: the run's own
    assert analyze(out, config_path=False)["config"] is None
    capsys.readouterr()
    assert main([str(out), "--config", str(tmp_path / "none.yaml")]) == 2
    err = capsys.readouterr().err
    assert "--config" in err and "no such file" in err


def test_a_bag_without_kite_steering_still_gets_j(run, tmp_path):
    """A review: J of (5.2) needs γ and γ_t only, but a bag without kite/steering (not recorded,
    or under another namespace) had "no controller answers" and no figure at all."""
    from kite_msgs_py import topics
    from kite_msgs_py.bag import BagWriter, read_messages

    out, summary = run
    with BagWriter(tmp_path / "nosteer", flush_interval_s=None) as w:
        for m in read_messages(out / "bag"):
            if m.topic != topics.absolute(topics.STEERING):
                w.write(m.topic, m.data, m.log_time_ns, msgtype=m.msgtype)
    again = analyze(tmp_path / "nosteer")
    assert again["mean_tracking_error"] == summary["mean_tracking_error"]
    assert again["settle_s"] == summary["settle_s"] and again["steering_rms"] is None
    assert "note" not in again


def test_positions_that_repeat_an_earlier_stamp_are_said(run, tmp_path, capsys):
    """A review: a sensor clock stepped back repeats stamps, and every answer with a repeated
    stamp was paired with the first set of it, the figures silently wrong. Counted and said."""
    from kite_msgs_py import cdr, topics
    from kite_msgs_py.bag import BagWriter, read_messages

    out, _ = run
    with BagWriter(tmp_path / "again", flush_interval_s=None) as w:
        positions = []
        for m in read_messages(out / "bag"):
            w.write(m.topic, m.data, m.log_time_ns, msgtype=m.msgtype)
            if m.topic == topics.absolute(topics.POSITION):
                positions.append(m)
        last = positions[-1].log_time_ns
        for k, m in enumerate(positions[:5]):  # 5 sets again under stamps already seen, elsewhere
            data = cdr.cdr_point_stamped(cdr.stamp_from_cdr(m.data), (100.0, 50.0 + k, 200.0))
            w.write(m.topic, data, last + (k + 1) * 100_000_000, msgtype=m.msgtype)
    assert main([str(tmp_path / "again"), "--json"]) == 0
    err = capsys.readouterr().err
    assert "kite-analyze: warning: 5 positions of" in err and "repeat the stamp of an earlier, different one" in err


def test_counters_of_a_restarted_controller_are_summed_over_its_processes():
    """A review: after a controller process restarted mid-flight, the summary's counts were the
    last process's only (stale_events 0 where the first had reported 3)."""
    from kite_sim.bagrun import BagContents, diagnostics_from_bag

    c = BagContents()
    reports = [{"sets_rejected": "2", "stale_events": "1"}, {"sets_rejected": "7", "stale_events": "3"},
               {"sets_rejected": "0", "stale_events": "0"},  # the new process
               {"sets_rejected": "1", "stale_events": "0"}, {"sets_rejected": "2", "stale_events": "1"}]
    for k, values in enumerate(reports):
        c.diagnostics.append((k * 10**9, [{"name": "kitetrack/controller", "level": "OK", "message": "tracking",
                                           "hardware_id": "/kite_controller", "values": values}]))
    d = diagnostics_from_bag(c)["kitetrack/controller"]
    assert d["totals"] == {"sets_rejected": 9, "stale_events": 4} and d["restarts"] == 1
    assert d["values"] == reports[-1]  # the last status as it was


def test_a_curve_moved_in_flight_but_not_in_the_config_is_said(run, tmp_path, capsys):
    """A review: a reference moved by an operator's set (not in the run's config) made the
    cross-track J measure against the configured curve, ~10× too large, unsaid. The bag's last
    kite/controller/reference_path is compared with the configured curve."""
    from kite_controller.reference import FigureEight
    from kite_msgs_py import cdr, topics
    from kite_msgs_py.bag import BagWriter, read_messages

    out, _ = run
    assert main([str(out), "--json"]) == 0
    assert "reference_path" not in capsys.readouterr().err  # the run's own: on its curve
    (tmp_path / "moved").mkdir()
    shutil.copy(out / "config.yaml", tmp_path / "moved" / "config.yaml")
    with BagWriter(tmp_path / "moved" / "bag", flush_interval_s=None) as w:
        last = 0
        for m in read_messages(out / "bag"):
            w.write(m.topic, m.data, m.log_time_ns, msgtype=m.msgtype)
            last = max(last, m.log_time_ns)
        points, tangents = FigureEight(elevation=0.45).sample_with_tangents(topics.REFERENCE_PATH_POINTS)
        w.write(topics.REFERENCE_PATH, cdr.cdr_reference_path(last, points, tangents), last)
    assert main([str(tmp_path / "moved"), "--json"]) == 0
    captured = capsys.readouterr()
    assert "kite/controller/reference_path lies up to" in captured.err and "moved in flight" in captured.err
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert summary["reference_path_offset"] > 0.02


def test_totals_over_restarts_for_other_nodes_and_no_sum_of_gauges():
    """The read-through: a node without the controller's counters (the nav adapter) had lost its
    restart sums, and a controller's non-counter number (a stamp) was summed at its restart."""
    from kite_sim.bagrun import BagContents, diagnostics_from_bag

    c = BagContents()
    for k, (sets, stamp, rejected) in enumerate([(100, 9000, 3), (5, 12000, 1)]):
        c.diagnostics.append((k, [{"name": "kitetrack/nav_adapter", "level": "OK", "message": "", "hardware_id": "",
                                   "values": {"sets": str(sets)}},
                                  {"name": "kitetrack/controller", "level": "OK", "message": "", "hardware_id": "",
                                   "values": {"sets_rejected": str(rejected), "last_stamp_ns": str(stamp)}}]))
    d = diagnostics_from_bag(c)
    assert d["kitetrack/nav_adapter"]["totals"] == {"sets": 105} and d["kitetrack/nav_adapter"]["restarts"] == 1
    assert d["kitetrack/controller"]["totals"] == {"sets_rejected": 4, "last_stamp_ns": 12000}


def test_a_non_finite_reference_is_left_out_of_j_and_said_not_made_j_nan(run, tmp_path, capsys):
    """A review: one NaN on kite/controller/reference (another controller's) made J and the
    maximum NaN, unsaid. It is an answer without a γ_t: left out of J (which stays within the
    one sample's share of the run's), counted and said, and still an answer (no stale command)."""
    from kite_msgs_py import cdr, topics
    from kite_msgs_py.bag import BagWriter, read_messages

    out, summary = run
    flight = tmp_path / "nanref"
    flight.mkdir()
    shutil.copy(out / "config.yaml", flight / "config.yaml")
    k = 0
    with BagWriter(flight / "bag", flush_interval_s=None) as w:
        for m in read_messages(out / "bag"):
            data = m.data
            if m.topic == topics.absolute(topics.REFERENCE):
                k += 1
                if k == 300:  # after settling
                    data = cdr.cdr_point_stamped(cdr.stamp_from_cdr(data), (math.nan, math.nan, math.nan))
            w.write(m.topic, data, m.log_time_ns, msgtype=m.msgtype)
    assert main([str(flight), "--json"]) == 0
    captured = capsys.readouterr()
    again = json.loads(captured.out)
    assert ("kite-analyze: warning: 1 references of " in captured.err
            and "are not finite (another controller's NaN?): their answers have no γ_t and are left out of J" in captured.err)
    assert again["message_counts"]["references_nonfinite"] == 1
    assert again["measurements"] == summary["measurements"] - 1
    assert math.isclose(again["mean_tracking_error"], summary["mean_tracking_error"], rel_tol=0.01)
    assert again["max_tracking_error"] <= summary["max_tracking_error"]
    assert again["stale_commands"] == summary["stale_commands"] == 0


def test_a_bag_without_tracking_telemetry_gets_j_with_the_run_s_config_too(run, tmp_path):
    """A review: without kite/controller/tracking (not recorded) the settling point comes from
    the answers' own γ_t arc length, but only without a config: with the run's config J was
    None and the note said the bag ended before settling. Now the same figures both ways, and
    the run's own (the arc length of γ_t advances as s_c does)."""
    from kite_msgs_py import topics
    from kite_msgs_py.bag import BagWriter, read_messages

    out, summary = run
    flight = tmp_path / "untracked"
    flight.mkdir()
    keep = {topics.absolute(t) for t in (topics.POSITION, topics.REFERENCE, topics.STEERING, topics.SIM_TRUTH)}
    with BagWriter(flight / "bag", flush_interval_s=None) as w:
        for m in read_messages(out / "bag"):
            if m.topic in keep:
                w.write(m.topic, m.data, m.log_time_ns, msgtype=m.msgtype)
    with_config = analyze(flight, config_path=out / "config.yaml")
    without = analyze(flight, config_path=False)
    for key in ("settle_s", "mean_tracking_error", "max_tracking_error", "cycles"):
        assert with_config[key] == without[key], key
    assert abs(with_config["settle_s"] - summary["settle_s"]) <= 0.1 + 1e-9
    assert math.isclose(with_config["mean_tracking_error"], summary["mean_tracking_error"], rel_tol=0.02)
    assert with_config["mean_cross_track_error"] is not None  # the config's curve is known


def test_the_cut_of_an_unclosed_bag_between_a_command_and_its_reference_is_no_stale_command():
    """A review: a killed writer's last chunk can end between an answer's command and its
    reference; that command had counted as the watchdog's (a stale command and a stale event
    that never were). In an unclosed bag the last instant of commands and answers is not
    counted; a closed bag's is."""
    import numpy as np

    from kite_sim.bagrun import BagContents, _stale_commands, _stale_events

    ms = 1_000_000
    c = BagContents()
    c.positions = {t * 100 * ms: (t * 100 * ms + 50 * ms, np.ones(3)) for t in range(5)}
    answered = [50, 150, 550]  # the sets of 0, 100 and 500 ms answered at their release
    c.references = [(t * ms, (t - 50) * ms, np.array([1.0, 0.0, 0.0])) for t in answered]
    c.steering = [(t * ms, 0.0) for t in (50, 150, 400, 550, 650)]  # 400: the watchdog's; 650: cut off
    c.complete = False
    assert _stale_commands(c) == 1 and _stale_events(c, 200 * ms, None) == 1
    c.complete = True  # closed: the command at 650 ms answers nothing, so it is the watchdog's
    assert _stale_commands(c) == 2 and _stale_events(c, 200 * ms, None) == 2


def test_a_run_without_a_controller_keeps_its_sim_time_as_its_duration(tmp_path):
    """A review: with no answer in the bag (--controller none) the duration was re-taken from
    the sets recorded (60.00000000000001 s of stamps) over the sim time of sim/truth (60.0)."""
    run_to_directory(SimulationConfig(settings=RunSettings(duration=5.0, controller="none")), tmp_path / "none",
                     plots=False)
    again = analyze(tmp_path / "none")
    assert again["duration_s"] == 5.0 and again["duration_source"] == "sim/truth"
    assert again["note"].startswith("no controller answers")


def test_the_actuator_bridges_reports_say_who_steered_and_for_how_long():
    """kite-analyze on a hardware bag: kite-actuator-bridge reports at once on a change of
    state, so its reports' log times give how long each state lasted (the fallback's flight
    among them), and its counts add up over a restart (a count that went down)."""
    from kite_sim.bagrun import BagContents, bridge_from_bag, diagnostics_from_bag
    from kite_sim.cli.analyze import _table

    def report(state, **counts):
        values = {"state": state, "forwarded": 0, "fallback_forwarded": 0, "fallback_takeovers": 0, "timeouts": 0,
                  **counts}
        return [{"name": "kitetrack/actuator_bridge", "level": "OK", "message": "", "hardware_id": "/kite1/b",
                 "values": {k: str(v) for k, v in values.items()}}]

    c = BagContents()
    s = 1_000_000_000
    c.diagnostics = [(0, report("forwarding", forwarded=1)), (1 * s, report("forwarding", forwarded=11)),
                     (2 * s, report("fallback", forwarded=21, fallback_takeovers=1)),
                     (5 * s, report("resuming", forwarded=22, fallback_forwarded=30, fallback_takeovers=1)),
                     (5 * s + s // 10, report("forwarding", forwarded=23, fallback_forwarded=30, fallback_takeovers=1)),
                     # the bridge restarted: its counts from 0 again
                     (6 * s, report("forwarding", forwarded=5))]
    got = bridge_from_bag(c)
    assert got["state_s"] == {"forwarding": 2.9, "fallback": 3.0, "resuming": 0.1} and got["last_state"] == "forwarding"
    assert (got["forwarded"], got["fallback_forwarded"], got["fallback_takeovers"]) == (23 + 5, 30, 1)
    assert bridge_from_bag(BagContents()) is None
    assert got == bridge_from_bag(c, diagnostics_from_bag(c))
    line = next(x for x in _table({"actuator_bridge": got}).splitlines() if "actuator bridge" in x)
    assert line.endswith("forwarding 2.9 s, fallback 3 s, resuming 0.1 s; 28 forwarded, 30 of the fallback's "
                         "(1 takeover), 0 timeouts")


def test_a_fallback_controllers_reports_are_kept_apart_from_the_ground_controllers():
    """Both controllers report as kitetrack/controller; the fallback's say it sends on
    kite/steering_fallback (steering_topic). Taken as one controller, their interleaved counts
    had looked like a restart at every report (39 in a 32-s flight) and been summed."""
    from kite_sim.bagrun import FALLBACK_STATUS, BagContents, diagnostics_from_bag

    def report(node, topic, sets):
        return {"name": "kitetrack/controller", "level": "OK", "message": "tracking", "hardware_id": node,
                "values": {"steering_topic": topic, "sets_completed": str(sets)}}

    c = BagContents()
    s = 1_000_000_000
    c.diagnostics = [(k * s, [report("/hil/kite_controller", "/hil/kite/steering", 10 * k + 10),
                              report("/kite_controller_fallback", "/kite/steering_fallback", 10 * k + 12)])
                     for k in range(5)]
    got = diagnostics_from_bag(c)
    ground, fallback = got["kitetrack/controller"], got[FALLBACK_STATUS]
    assert (ground["restarts"], ground["totals"]["sets_completed"]) == (0, 50)
    assert (fallback["restarts"], fallback["totals"]["sets_completed"]) == (0, 52)
    assert fallback["hardware_id"] == "/kite_controller_fallback"

