"""kite-replay: a recorded bag drives a fresh controller node to the same commands, and
topics are republished with their recorded timing and /clock.

Own ROS domain per graph, every process in its own session, killed in a finally.
"""

from __future__ import annotations

import collections
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kite_msgs_py import topics
from kite_msgs_py.bag import read_messages
from kite_msgs_py.cdr import float64_from_cdr, stamp_from_cdr
from test_ros_stack import next_domain, ros_env, spawn, stop

pytestmark = pytest.mark.ros


class Listener:
    """An rclpy node in this process, in the graph's domain, that keeps what it hears."""

    def __init__(self, domain: int, subscribe: dict[str, type]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("replay_listener", context=self.ctx)
        self.heard: dict[str, list[tuple[float, bytes]]] = collections.defaultdict(list)
        self.subs = {}
        for topic, cls in subscribe.items():
            self.subs[topic] = self.node.create_subscription(
                cls, topic, lambda d, t=topic: self.heard[t].append((time.monotonic(), d)),
                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _recorded_run(tmp_path: Path, duration: str = "12") -> Path:
    from kite_sim.cli.fly import main

    out = tmp_path / "run"
    assert main(["--transport", "inprocess", "--out", str(out), "--no-plots", "--json", "--duration", duration,
                 "--turbulence", "1.0", "--seed", "5", "--latency", "0.04"]) == 0
    return out


def _stale_commands(heard: list[tuple[float, bytes]]) -> int:
    """The most stale (watchdog) commands kite-controller's /diagnostics reported [count]."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    from kite_msgs_py.diagnostics import status_name, status_to_dict

    counts = [int(d["values"]["stale_commands"]) for _, data in heard
              for d in map(status_to_dict, deserialize_message(data, DiagnosticArray).status)
              if d["name"] == status_name("controller") and "stale_commands" in d["values"]]
    assert counts, "kite-controller reported no status"
    return max(counts)


def _replay_into_a_fresh_controller(tmp_path: Path, replay_opts: list[str], stall_after: int | None = None):
    """A 12-s run's measurement sets replayed into a fresh kite-controller (the run's own
    parameters, on the replay's /clock): (the bag's steering, the bag's reference stamps, the
    steering heard, the reference stamps heard, the controller's stale commands).
    ``stall_after``: SIGSTOP the controller for 0.4 s of wall time (1.6 s of log time at
    rate 4) once it has answered that many sets, while the replay still runs."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from std_msgs.msg import Float64

    from kite_sim.ros_fly import write_params
    from kite_sim.runner import ClosedLoop, load_simulation_config

    run = _recorded_run(tmp_path)
    cfg = load_simulation_config(run / "config.yaml")
    loop = ClosedLoop(cfg)
    params = write_params(tmp_path / "params.yaml", loop.config, loop.plant.config, tmp_path / "unused", False)
    bag_steering = [float64_from_cdr(m.data) for m in read_messages(run / "bag", ["/kite/steering"])]
    bag_refs = [stamp_from_cdr(m.data) for m in read_messages(run / "bag", ["/kite/controller/reference"])]
    assert len(bag_steering) == len(bag_refs) == 120

    domain = next_domain()
    env = ros_env(domain)
    controller = spawn([sys.executable, "-m", "kite_controller.node", "--ros-args", "--params-file", str(params)],
                       env, tmp_path / "controller.log")
    replay = None
    heard = {topics.STEERING: Float64, topics.REFERENCE: PointStamped, topics.DIAGNOSTICS: DiagnosticArray}
    listener = Listener(domain, heard)
    try:
        assert listener.spin_until(lambda: all(s.get_publisher_count() > 0 for s in listener.subs.values()), 60.0)
        replay = spawn([sys.executable, "-m", "kite_sim.replay", str(run), "--topics", "measurement", *replay_opts,
                        "--wait-subscribers", "1"], env, tmp_path / "replay.log")
        if stall_after is not None:
            assert listener.spin_until(lambda: len(listener.heard[topics.REFERENCE]) >= stall_after, 60.0)
            os.kill(controller.pid, signal.SIGSTOP)
            try:
                listener.spin_until(lambda: False, 0.4)
                # the stall fell within the replay: it had sets left to send
                assert replay.poll() is None and len(listener.heard[topics.REFERENCE]) < len(bag_refs)
            finally:
                os.kill(controller.pid, signal.SIGCONT)
        assert listener.spin_until(lambda: replay.poll() is not None, 90.0), "replay did not finish"
        assert replay.returncode == 0, (tmp_path / "replay.log").read_text()
        listener.spin_until(lambda: len(listener.heard[topics.REFERENCE]) >= len(bag_refs)
                            and len(listener.heard[topics.STEERING]) >= len(bag_steering), 10.0)
        listener.spin_until(lambda: False, 0.3)  # a held command beyond them, and the last status
    finally:
        if replay is not None:
            stop(replay)
        stop(controller)
        listener.close()
    steering = [float64_from_cdr(d) for _, d in listener.heard[topics.STEERING]]
    refs = [stamp_from_cdr(d) for _, d in listener.heard[topics.REFERENCE]]
    return bag_steering, bag_refs, steering, refs, _stale_commands(listener.heard[topics.DIAGNOSTICS])


def test_replayed_bag_drives_a_fresh_controller_to_the_same_commands(tmp_path):
    """On the recorded timing (4x): the same 120 answers, in order, and the same commands. A
    controller preempted for more than 0.125 s meanwhile (measurement_timeout / 4) takes a
    /clock that far ahead of its queued sets and sends a held (stale) command, as it would on
    a wall clock (docs/ros.md, "Replay"): every command beyond the 120 answers is one of the
    stale commands it reports, and its commands are the recorded ones up to the first
    difference (after a gap they differ). The lockstep test below asserts the whole sequence
    whatever the machine's load."""
    bag_steering, bag_refs, steering, refs, stale = _replay_into_a_fresh_controller(tmp_path, ["--rate", "4"])
    assert refs == bag_refs  # every set answered, in order, with its stamp
    assert len(steering) == len(bag_steering) + stale
    if stale == 0:  # the controller kept up
        np.testing.assert_allclose(steering, bag_steering, rtol=1e-12, atol=0.0)
    else:
        first = next((i for i, (u, v) in enumerate(zip(steering, bag_steering)) if u != v), len(bag_steering))
        assert first > 0
        np.testing.assert_allclose(steering[:first], bag_steering[:first], rtol=1e-12, atol=0.0)


def test_a_lockstep_replay_gives_the_same_commands_through_a_stalled_controller(tmp_path):
    """--lockstep waits for each answer: a controller stopped for 0.4 s mid-replay (at 4x, so
    the stall falls well inside the replay) still gives the recorded 120 commands, one per
    set and no other. On the recorded timing at 4x without --lockstep that
    stall (1.6 s of log time, more than measurement_timeout) cost a held command and changed
    the ones after it: the controller took a /clock that far ahead of the sets queued for it
    (CI, stop 26)."""
    bag_steering, bag_refs, steering, refs, stale = _replay_into_a_fresh_controller(
        tmp_path, ["--lockstep", "--rate", "4"], stall_after=40)
    assert refs == bag_refs and stale == 0
    np.testing.assert_allclose(steering, bag_steering, rtol=1e-12, atol=0.0)
    log = (tmp_path / "replay.log").read_text()
    assert "not answered" not in log and "has not acknowledged" not in log


def test_a_lockstep_replay_into_a_controller_that_answers_nothing_stops_with_exit_1(tmp_path):
    """An inactive controller (autostart false) answers no set: after three complete sets
    unanswered within --answer-timeout the replay stops, says why, and exits 1 (it had
    waited out every set, 5 s each)."""
    run = _recorded_run(tmp_path, duration="3")
    params = tmp_path / "params.yaml"
    params.write_text("/**/kite_controller:\n  ros__parameters:\n    use_sim_time: true\n    autostart: false\n")
    env = ros_env(next_domain())
    controller = spawn([sys.executable, "-m", "kite_controller.node", "--ros-args", "--params-file", str(params)],
                       env, tmp_path / "controller.log")
    replay = None
    try:
        replay = spawn([sys.executable, "-m", "kite_sim.replay", str(run), "--topics", "measurement", "--lockstep",
                        "--answer-timeout", "0.5"], env, tmp_path / "replay.log")
        code = replay.wait(timeout=90.0)
    finally:
        if replay is not None:
            stop(replay)
        stop(controller)
    log = (tmp_path / "replay.log").read_text()
    assert code == 1, log
    assert "the controller answered none of the last 3 complete measurement sets within --answer-timeout 0.5 s" in log
    assert log.count("was not answered within 0.5 s") >= 1


def test_replay_republishes_topics_with_their_timing_and_clock(tmp_path):
    from geometry_msgs.msg import PointStamped, Vector3Stamped
    from rosgraph_msgs.msg import Clock

    run = _recorded_run(tmp_path, duration="3")
    domain = next_domain()
    wanted = {topics.POSITION: PointStamped, topics.WIND: Vector3Stamped, topics.CLOCK: Clock}
    listener = Listener(domain, wanted)
    replay = None
    try:
        replay = spawn([sys.executable, "-m", "kite_sim.replay", str(run / "bag"), "--topics", topics.POSITION,
                        topics.WIND, "--rate", "2", "--wait-subscribers", "1"], ros_env(domain),
                       tmp_path / "replay.log")
        assert listener.spin_until(lambda: replay.poll() is not None, 60.0)
        assert replay.returncode == 0, (tmp_path / "replay.log").read_text()
        listener.spin_until(lambda: len(listener.heard[topics.WIND]) >= 31, 5.0)
    finally:
        if replay is not None:
            stop(replay)
        listener.close()
    recorded = {t: list(read_messages(run / "bag", [topics.absolute(t)])) for t in (topics.POSITION, topics.WIND)}
    for topic, msgs in recorded.items():
        assert [d for _, d in listener.heard[topic]] == [m.data for m in msgs], topic  # the very bytes
    clock = [stamp_from_cdr(d) for _, d in listener.heard[topics.CLOCK]]
    log_times = sorted({m.log_time_ns for msgs in recorded.values() for m in msgs})
    assert set(clock) <= set(log_times) and clock[-1] == log_times[-1] and clock == sorted(clock)
    # recorded timing at rate 2: 3.04 s of log time in ~1.5 s of wall time
    arrivals = [t for t, _ in listener.heard[topics.POSITION]]
    assert 1.2 < arrivals[-1] - arrivals[0] < 3.0


@pytest.mark.parametrize("opts, line", [
    (["--rate", "nan"], "--rate = nan is out of range: must be >= 0 and finite (0: as fast as possible)"),
    (["--start", "inf"], "--start = inf is out of range: must be >= 0 and finite [s of log time]"),
    (["--end", "-1"], "--end = -1.0 is out of range: must be >= 0 and finite [s of log time]"),
    (["--start", "5", "--end", "2"], "--end = 2.0 is out of range: must be > --start = 5.0 [s]"),
    (["--wait-timeout", "nan"], "--wait-timeout = nan is out of range: must be > 0 and finite [s]"),
    (["--wait-subscribers", "-1"], "--wait-subscribers = -1 is out of range: must be >= 0"),
    (["--lockstep", "--answer-timeout", "0"], "--answer-timeout = 0.0 is out of range: must be > 0 and finite [s]"),
    (["--answer-timeout", "2"], "--answer-timeout is for --lockstep: without it the replay waits for no answer"),
    (["--lockstep", "--no-clock"], "--lockstep with --no-clock: the controller answers each set at its log time on "
                                   "the replay's /clock"),
])
def test_bad_replay_options_are_refused_in_one_line_before_ros_starts(opts, line, capsys):
    from kite_sim.replay import main

    assert main(["some_run", *opts]) == 2
    assert capsys.readouterr().err.strip() == f"kite-replay: error: {line}"


def test_a_params_file_that_cannot_be_read_is_refused_in_one_line(tmp_path, capsys):
    """rclpy.init refuses a missing params file: the node says so in one line (without rcl's
    source locations) and exits 2 instead of raising."""
    from kite_sim.nodes.plant_node import main

    assert main(["--ros-args", "--params-file", str(tmp_path / "missing.yaml")]) == 2
    err = [x for x in capsys.readouterr().err.strip().splitlines() if not x.startswith("[ERROR]")]
    assert err == [f"kite-plant: error: failed to initialize rcl: Couldn't parse params file: '--params-file "
                   f"{tmp_path / 'missing.yaml'}'. Error: Error opening YAML file (ROS arguments)"]


class _Replay:
    """A :class:`~kite_sim.replay.Replayer` built in this process (its own ROS domain), to see
    what it would publish without running it."""

    def __init__(self, *argv: str) -> None:
        import rclpy

        from kite_sim.nodes import ShutdownFlag
        from kite_sim.replay import Replayer, make_parser

        self.ctx_ok = False
        rclpy.init(domain_id=next_domain())
        self.ctx_ok = True
        self.replayer = None
        try:
            self.replayer = Replayer(ShutdownFlag(), make_parser().parse_args(list(argv)))
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        import rclpy

        if self.replayer is not None:
            self.replayer.node.destroy_node()
        if self.ctx_ok:
            rclpy.try_shutdown()
            self.ctx_ok = False


def _replayer(*argv: str):
    """(messages, published topics) a replay of ``argv`` would send; StartupError as raised."""
    r = _Replay(*argv)
    try:
        return r.replayer.messages, set(r.replayer._pubs)
    finally:
        r.close()


def _with_foreign_topic(src: Path, out: Path) -> int:
    """``src``'s bag again at ``out`` (one MCAP file) plus /driver/status, a driver's own type
    that is not installed here, beside every position; returns how many of those it holds."""
    from mcap.writer import Writer

    out.mkdir()
    n = 0
    with open(out / f"{out.name}_0.mcap", "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        schema = w.register_schema("my_driver_msgs/msg/Status", "ros2msg", b"float64 x")
        foreign = w.register_channel("/driver/status", "cdr", schema)
        channels = {}
        for m in read_messages(src):
            if m.topic not in channels:
                s = w.register_schema(m.msgtype, "ros2msg", b"")
                channels[m.topic] = w.register_channel(m.topic, "cdr", s)
            w.add_message(channels[m.topic], m.log_time_ns, m.data, m.publish_time_ns)
            if m.topic == topics.absolute(topics.POSITION):
                w.add_message(foreign, m.log_time_ns, b"\x00\x01\x00\x00" + bytes(8), m.publish_time_ns)
                n += 1
        w.finish()
    return n


def test_a_topic_whose_type_is_not_installed_is_left_out_or_refused_when_asked_for(tmp_path):
    """A hardware bag holds a driver's own message type: the replay leaves that topic out (it
    had ended with a ModuleNotFoundError traceback, a QA pass), and refuses in one line when
    --topics names it."""
    from kite_sim.nodes import StartupError

    run = _recorded_run(tmp_path, duration="3")
    bag = tmp_path / "foreign"
    added = _with_foreign_topic(run / "bag", bag)
    recorded = list(read_messages(run / "bag"))
    messages, published = _replayer(str(bag), "--rate", "0")
    assert added == sum(m.topic == topics.absolute(topics.POSITION) for m in recorded) > 0
    assert len(messages) == len([m for m in recorded if m.topic != topics.CLOCK])
    assert published == {m.topic for m in recorded} - {topics.CLOCK}
    with pytest.raises(StartupError, match=r"^--topics: cannot replay /driver/status \(my_driver_msgs/msg/Status\): "
                                           r"the message type is not installed here$"):
        _replayer(str(bag), "--topics", "/driver/status", topics.POSITION)


def test_a_bag_of_several_kites_replays_the_one_chosen(tmp_path):
    """Two kites under /kite1 and /kite2 would both come out on the replay node's topics: the
    replay asks for --namespace in one line (as kite-analyze), and replays the chosen kite's
    topics and the shared /diagnostics."""
    from kite_msgs_py import bag as bagmod
    from kite_sim.nodes import StartupError

    run = _recorded_run(tmp_path, duration="3")
    recorded = [m for m in read_messages(run / "bag") if m.topic != topics.CLOCK]
    two = tmp_path / "two"
    with bagmod.BagWriter(two, flush_interval_s=None) as w:
        for m in recorded:
            for ns in ("/kite1", "/kite2"):
                if m.topic != topics.DIAGNOSTICS or ns == "/kite1":
                    topic = m.topic if m.topic == topics.DIAGNOSTICS else ns + m.topic
                    w.write(topic, m.data, m.log_time_ns, m.publish_time_ns, msgtype=m.msgtype)
    with pytest.raises(StartupError, match=r"^the bag holds several kites \(/kite1, /kite2\); choose one with "
                                           r"--namespace$"):
        _replayer(str(two), "--rate", "0")
    messages, published = _replayer(str(two), "--rate", "0", "--namespace", "kite2")
    assert len(messages) == len(recorded)
    assert published == {m.topic if m.topic == topics.DIAGNOSTICS else "/kite2" + m.topic for m in recorded}
    # the kite is chosen from the whole bag, whatever --topics keeps (a review: without the
    # positions both kites' commands came out on the same topics)
    with pytest.raises(StartupError, match=r"^the bag holds several kites"):
        _replayer(str(two), "--rate", "0", "--topics", "commands")
    _, published = _replayer(str(two), "--rate", "0", "--topics", "commands", "--namespace", "/kite1")
    commands = {topics.absolute(t) for t in (topics.STEERING, topics.POWER_SETTING, topics.REEL_SPEED)}
    assert published == {"/kite1" + t for t in commands if any(m.topic == t for m in recorded)} != set()


def test_start_replays_the_latched_reference_path_first(tmp_path):
    """The reference path is published once, at the start, and latched: --start 1 still sends
    it, first, at the first replayed log time (it was dropped with the first second, and a
    viewer never had its figure eight)."""
    from kite_sim.nodes import StartupError

    run = _recorded_run(tmp_path, duration="3")
    path = topics.absolute(topics.REFERENCE_PATH)
    recorded = [m for m in read_messages(run / "bag") if m.topic != topics.CLOCK]
    assert [m.log_time_ns for m in recorded if m.topic == path] == [recorded[0].log_time_ns]
    messages, _ = _replayer(str(run), "--rate", "0", "--start", "1")
    later = [m for m in recorded if m.log_time_ns >= recorded[0].log_time_ns + 1_000_000_000]
    assert messages[0].topic == path and messages[0].log_time_ns == later[0].log_time_ns
    assert messages[0].data == next(m.data for m in recorded if m.topic == path)
    assert messages[1:] == later
    only, _ = _replayer(str(run), "--rate", "0", "--start", "1", "--topics", topics.REFERENCE_PATH)
    assert [m.topic for m in only] == [path]
    with pytest.raises(StartupError, match=r"^no messages to replay in "):  # past the end: nothing to replay
        _replayer(str(run), "--rate", "0", "--start", "100")


def test_a_lockstep_replay_needs_the_whole_set_and_not_the_recorded_answers(tmp_path):
    """--lockstep waits for the answer to each complete set: without the five measurement
    topics none would complete, and with the bag's own controller/reference the replay would
    hear its recorded answers instead of the controller's; both refused in one line."""
    from kite_sim.nodes import StartupError

    run = _recorded_run(tmp_path, duration="1")
    with pytest.raises(StartupError, match=r"^--lockstep waits for the answer to each measurement set, but "
                                           r"kite/attitude, kite/velocity are not replayed \(--topics measurement"):
        _replayer(str(run), "--lockstep", "--topics", topics.POSITION, topics.ACCELERATION, topics.APPARENT_WIND)
    with pytest.raises(StartupError, match=r"^--lockstep waits for the controller's kite/controller/reference, so "
                                           r"it cannot replay /kite/controller/reference too"):
        _replayer(str(run), "--lockstep", "--topics", "measurement", topics.REFERENCE)
    messages, published = _replayer(str(run), "--lockstep", "--topics", "measurement")
    assert published == {topics.absolute(t) for t in topics.MEASUREMENT_TOPICS}


@pytest.mark.parametrize("sig, waiting", [(2, False), (15, True), (1, False)])
def test_a_stopped_replay_says_how_far_it_got_and_exits_with_the_signal(tmp_path, sig, waiting):
    """SIGINT, SIGTERM or SIGHUP ends a replay with 128 + the signal and a line saying how many
    of its messages went out; it had exited 0 (as a finished replay), or, while it waited for
    subscribers, said they had not come within the timeout (SIGHUP killed it outright)."""
    run = _recorded_run(tmp_path, duration="3")
    log = tmp_path / "replay.log"
    opts = ["--wait-subscribers", "1"] if waiting else ["--rate", "0.2"]
    proc = spawn([sys.executable, "-m", "kite_sim.replay", str(run), *opts], ros_env(next_domain()), log)
    try:
        deadline = time.monotonic() + 60.0
        while not (log.exists() and "replaying" in log.read_text()) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
        code = stop(proc, sig)
    finally:
        stop(proc)
    total = len([m for m in read_messages(run / "bag") if m.topic != topics.CLOCK])
    text = log.read_text()
    assert code == 128 + sig, text
    lines = [line for line in text.splitlines() if "interrupted after" in line]
    assert len(lines) == 1 and lines[0].endswith(f" of {total} messages"), text
    assert ("interrupted after 0 of" in lines[0]) == waiting and "within" not in text


def test_a_hung_up_recorder_drains_and_closes_its_bag(tmp_path):
    """kite-record whose terminal closes (SIGHUP) stops as on SIGINT: every message it was
    sent is in the bag, which is closed and indexed (SIGHUP had killed it: no index, the last
    ~0.1 s of messages lost; a QA pass)."""
    from kite_msgs_py.bag import is_complete

    run = _recorded_run(tmp_path, duration="3")
    domain = next_domain()
    rec = tmp_path / "rec"
    recorder = spawn([sys.executable, "-m", "kite_sim.nodes.recorder", "--out", str(rec), "--topics",
                      topics.POSITION], ros_env(domain), tmp_path / "recorder.log")
    replay = None
    try:
        replay = spawn([sys.executable, "-m", "kite_sim.replay", str(run), "--topics", topics.POSITION, "--rate", "0",
                        "--no-clock", "--wait-subscribers", "1"], ros_env(domain), tmp_path / "replay.log")
        assert replay.wait(timeout=90) == 0, (tmp_path / "replay.log").read_text()
        code = stop(recorder, signal.SIGHUP)
    finally:
        if replay is not None:
            stop(replay)
        stop(recorder)
    assert code == 0, (tmp_path / "recorder.log").read_text()
    sent = [m.data for m in read_messages(run / "bag", [topics.absolute(topics.POSITION)])]
    assert is_complete(rec) and [m.data for m in read_messages(rec)] == sent


def test_a_kite_s_own_topics_are_replayed_relative_to_its_namespace():
    """A review: under `-r __ns:=/kite1`, a /kite1 bag's contract topics came out under /kite1
    but its driver's /kite1/ins/temperature under /kite1/kite1/ins/temperature."""
    from kite_sim.replay import replay_name

    assert replay_name("/kite1/kite/position", "/kite1") == "kite/position"
    assert replay_name("/kite1/nav/wind", "/kite1") == "nav/wind"
    assert replay_name("/kite1/ins/temperature", "/kite1") == "ins/temperature"
    assert replay_name("/station/wind_speed", "/kite1") == "station/wind_speed"
    assert replay_name("/ins/temperature", "") == "ins/temperature"
    assert replay_name("/diagnostics", "/kite1") == "/diagnostics"
