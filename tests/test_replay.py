"""kite-replay: a recorded bag drives a fresh controller node to the same commands, and
topics are republished with their recorded timing and /clock.

Own ROS domain per graph, every process in its own session, killed in a finally.
"""

from __future__ import annotations

import collections
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kite_msgs_py import topics
from kite_msgs_py.bag import read_messages
from kite_sim.nodes import float64_value, header_stamp_ns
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


def test_replayed_bag_drives_a_fresh_controller_to_the_same_commands(tmp_path):
    from geometry_msgs.msg import PointStamped
    from std_msgs.msg import Float64

    from kite_sim.ros_fly import write_params
    from kite_sim.runner import ClosedLoop, load_simulation_config

    run = _recorded_run(tmp_path)
    cfg = load_simulation_config(run / "config.yaml")
    loop = ClosedLoop(cfg)
    params = write_params(tmp_path / "params.yaml", loop.config, loop.plant.config, tmp_path / "unused", False)
    bag_steering = [float64_value(m.data) for m in read_messages(run / "bag", ["/kite/steering"])]
    bag_refs = [header_stamp_ns(m.data) for m in read_messages(run / "bag", ["/kite/controller/reference"])]
    assert len(bag_steering) == len(bag_refs) == 120

    domain = next_domain()
    env = ros_env(domain)
    controller = spawn([sys.executable, "-m", "kite_controller.node", "--ros-args", "--params-file", str(params)],
                       env, tmp_path / "controller.log")
    replay = None
    listener = Listener(domain, {topics.STEERING: Float64, topics.REFERENCE: PointStamped})
    try:
        assert listener.spin_until(lambda: all(s.get_publisher_count() > 0 for s in listener.subs.values()), 60.0)
        replay = spawn([sys.executable, "-m", "kite_sim.replay", str(run), "--topics", "measurement", "--rate", "4",
                        "--wait-subscribers", "1"], env, tmp_path / "replay.log")
        assert listener.spin_until(lambda: replay.poll() is not None, 90.0), "replay did not finish"
        assert replay.returncode == 0, (tmp_path / "replay.log").read_text()
        listener.spin_until(lambda: len(listener.heard[topics.REFERENCE]) >= len(bag_refs), 10.0)
    finally:
        if replay is not None:
            stop(replay)
        stop(controller)
        listener.close()
    steering = [float64_value(d) for _, d in listener.heard[topics.STEERING]]
    refs = [header_stamp_ns(d) for _, d in listener.heard[topics.REFERENCE]]
    assert refs == bag_refs
    np.testing.assert_allclose(steering, bag_steering, rtol=1e-12, atol=0.0)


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
    clock = [header_stamp_ns(d) for _, d in listener.heard[topics.CLOCK]]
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
