"""``kite-record``: record topics to a rosbag2-compatible MCAP bag, raw bytes, no re-encoding.

Every topic is subscribed with ``raw=True`` and the contract's QoS and written as received
(:class:`kite_msgs_py.bag.BagWriter`: chunks reach the disk at least every 0.5 s, so a
recorder killed with SIGKILL leaves every message older than 1 s readable; SIGINT or
SIGTERM drain the subscriptions for ``ros.drain`` s and close the bag indexed, with its
``metadata.yaml``).

Log times. With ``ros.sim_time`` (what ``kite-fly`` uses) the log time of a message is the
sim time that was current when it was *published*: the recorder keeps the history of
``/clock`` with each message's DDS source timestamp and gives a message the ``/clock``
value that was last published before it. In the lockstep graph every message of an
instant is published after that instant's ``/clock`` and before the next one, so the log
times are exact and independent of how far the recorder lags behind — a measurement set
is logged at its release time (stamp + latency + its jitter), a command at the instant it answers, as
the in-process runner logs them. Telemetry published by the controller after its command
may be logged at the next instant if the plant is quicker. Without ``ros.sim_time`` the
log time is the receive time on the wall clock.

Usage::

    kite-record --out runs/hil/bag                       # the contract topics (topics.RECORDED_TOPICS)
    kite-record --out b --topics measurement kite/steering --sim-time --ros-args -r __ns:=/kite1
"""

from __future__ import annotations

import argparse
import array
import bisect
import dataclasses
import functools
import shutil
import sys
import time
from pathlib import Path

from kite_msgs_py import diagnostics as dg
from kite_msgs_py import qos, topics
from kite_msgs_py.cdr import stamp_from_cdr
from kite_msgs_py.config import Config, param

from . import NODE_OPTIONS, Diagnostics, StartupError, declare_config, node_args, run_node, spin

__all__ = ["NODE_NAME", "RecorderConfig", "Recorder", "topic_items", "parse_topics", "main"]

NODE_NAME = "kite_recorder"
#: group names accepted in topic lists
TOPIC_GROUPS = {
    "measurement": topics.MEASUREMENT_TOPICS,
    "commands": topics.COMMAND_TOPICS,
    "telemetry": topics.TELEMETRY_TOPICS,
    "all": topics.RECORDED_TOPICS,
    "viz": topics.VIZ_TOPICS,
    # what kite-actuator-bridge sent the actuator (the commands as clipped, and its fail-safe's)
    "actuator": topics.ACTUATOR_TOPICS,
    # the fallback controller's commands and telemetry (kite-controller --role fallback)
    "fallback": topics.FALLBACK_TOPICS,
}
_CLOCK_HISTORY = 20000
#: reader history depth of /clock [messages] (the recorded topics keep all: ``_reader_qos``)
READER_DEPTH = 1000
#: after a wake-up that took messages, sleep this long before the next [s] (one batch)
BATCH_S = 0.01


_ACTUATOR_MESSAGES = tuple(topics.ACTUATOR_MESSAGE_TYPES)  # (the config's field ``topics`` shadows the module)


@dataclasses.dataclass(frozen=True)
class RecorderConfig(Config):
    """Settings of ``kite-record`` (parameters ``ros.*``; the command line sets them too)."""

    section = "ros"
    output: str = param("", doc="bag directory to create (must not exist or be empty)")
    topics: str = param("", doc="topics to record, separated by commas or spaces (names or groups "
                                "measurement, commands, telemetry, all); empty: all contract topics")
    require: str = param("", doc="topics that must have a matched publisher before the recorder reports ready")
    sim_time: bool = param(False, doc="log times from /clock at publication (exact in the lockstep graph)")
    drain: float = param(0.3, ge=0.0, le=60.0, unit="s", doc="on SIGINT/SIGTERM keep receiving this long")
    flush_interval: float = param(0.5, gt=0.0, le=10.0, unit="s", doc="close a bag chunk at least this often")
    actuator_message: str = param("multi_array", choices=_ACTUATOR_MESSAGES,
                                  doc="the type actuator/command is recorded as: kite-actuator-bridge's bridge.message "
                                      "(a reader of the other type does not match its writer)")


def topic_items(text: str | list[str] | tuple[str, ...]) -> list[str]:
    """The names and group names given, from a list or a comma/space-separated string (or
    a list of such strings), in order, groups not expanded."""
    parts = [text] if isinstance(text, str) else list(text)
    return [t for x in parts for t in x.replace(",", " ").split()]


def parse_topics(text: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Topic names from a list or a comma/space-separated string; groups expanded, order kept."""
    out: list[str] = []
    for item in topic_items(text):
        for t in TOPIC_GROUPS.get(item, (item,)):
            if t not in out:
                out.append(t)
    return tuple(out)


class Recorder:
    """The ``kite-record`` node (see the module docstring)."""

    def __init__(self, stop, cli: argparse.Namespace | None = None, node=None) -> None:
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock

        from kite_msgs_py.bag import BagWriter

        from . import _import_type

        self.stop = stop
        self.node = node or Node(NODE_NAME, **NODE_OPTIONS)
        cfg: RecorderConfig = declare_config(self.node, {"ros": RecorderConfig})["ros"]
        if cli is not None:
            changes = {k: v for k, v in (("output", cli.out), ("topics", " ".join(cli.topics or []) or None),
                                         ("require", " ".join(cli.require or []) or None),
                                         ("drain", cli.drain), ("actuator_message", getattr(cli, "actuator_message", None)))
                       if v is not None}
            if cli.sim_time:
                changes["sim_time"] = True
            cfg = cfg.replace(**changes)
        if not cfg.output:
            raise StartupError("ros.output (--out) is required: the bag directory to write")
        self.config = cfg
        names = parse_topics(cfg.topics) or topics.RECORDED_TOPICS
        required = parse_topics(cfg.require)
        unknown = [t for t in required if t not in names]
        if unknown:
            raise StartupError(f"required topic {unknown[0]} is not among the recorded topics")
        types = {}
        for t in names:
            try:
                types[t] = (topics.ACTUATOR_MESSAGE_TYPES[cfg.actuator_message]
                            if topics.relative(t) == topics.ACTUATOR_COMMAND else topics.message_type(t))
            except KeyError:
                raise StartupError(f"topic {t} is not a kitetrack topic; its type is unknown") from None
        if topics.CLOCK in names:
            raise StartupError("/clock is not recorded: the log times are sim time already")
        namespace = self.node.get_namespace()
        made = not Path(cfg.output).exists()  # (BagWriter takes an empty directory that is there)
        try:
            self.bag = BagWriter(cfg.output, namespace="" if namespace == "/" else namespace,
                                 flush_interval_s=cfg.flush_interval)
        except (FileExistsError, OSError) as exc:
            raise StartupError(f"cannot create bag {cfg.output}: {exc}") from None
        try:
            n = self.node
            # int64 arrays, 8 bytes an entry: lists held a Python int each (~96 bytes a pair, 1.9 MB
            # when full, which the 10-Hz /clock fills in 2000 s of flight: the soak's "growth")
            self._clock_src = array.array("q")
            self._clock_sim = array.array("q")
            self._clock_type = Clock
            self._clock_trimmed = False
            self._clock_sub = None
            if cfg.sim_time:
                from rclpy.qos import QoSProfile, ReliabilityPolicy

                # created first: when /clock and data are both waiting, the executor takes /clock first
                self._clock_sub = n.create_subscription(
                    Clock, topics.CLOCK, self._on_clock, QoSProfile(depth=READER_DEPTH, reliability=ReliabilityPolicy.RELIABLE),
                    raw=True)
            self.counts = {t: 0 for t in names}
            self._subs = {}
            for t in names:
                self.bag.add_topic(t, types[t], qos.qos_spec(t))
                self._subs[t] = n.create_subscription(_import_type(types[t]), t, functools.partial(self._on_message, t),
                                                      self._reader_qos(t), raw=True)
            self.required = required
            self.ready = not required
            self.errors = 0
            self.bad_clocks = 0  # malformed /clock messages ignored (also in errors)
            self.diag = Diagnostics(n, "recorder")
            self.closed = False
            n.get_logger().info(f"recording {len(names)} topics to {cfg.output} "
                                f"({'sim time from /clock' if cfg.sim_time else 'wall time'})")
        except BaseException:  # a bag of its header only, left open, would refuse the next --out (a review)
            try:
                self.bag.close()
            except Exception:  # noqa: BLE001 - the start's own error is the one to tell
                pass
            if made:
                shutil.rmtree(self.bag.path, ignore_errors=True)
            else:  # the directory was the user's, empty: empty again
                for path in (self.bag.mcap_path, self.bag.metadata_path):
                    path.unlink(missing_ok=True)
            raise

    @staticmethod
    def _reader_qos(topic: str):
        """The contract's QoS with a reader history that keeps all: a recorder that lags
        behind (a chunk being compressed, a slow wake-up, a disk that stalls) must queue, not
        overwrite. History is not part of QoS matching, so every contract publisher still
        matches. Fast DDS holds up to 5000 samples a topic for the recorder to take; past
        that it refuses the next and does not acknowledge it, so a reliable writer keeps it
        (within its own history) and resends it; a stall beyond that can still lose some. A
        keep-last history of 1000 had acknowledged and overwritten the oldest: docs/ros.md,
        "A recorder whose own thread falls behind", with the runs measured."""
        from rclpy.qos import HistoryPolicy

        profile = qos.qos_profile(topic)
        profile.history = HistoryPolicy.KEEP_ALL
        return profile

    # ------------------------------------------------------------------ time
    def _add_clock(self, item) -> None:
        data, info = item
        try:  # parse first: the two histories must stay the same length
            sim = stamp_from_cdr(data)  # Clock = one builtin_interfaces/Time
            src = int(info.get("source_timestamp", 0)) if isinstance(info, dict) else 0
            if sim < 0:  # a bag's log times are unsigned: it could not be written
                raise ValueError(f"negative time {sim} ns")
            if not -2**63 <= src < 2**63:  # the histories are int64 arrays
                raise ValueError(f"source timestamp {src} ns beyond int64")
        except Exception as exc:  # noqa: BLE001 - a malformed /clock is counted, never fatal
            self.errors += 1
            self.bad_clocks += 1
            self.node.get_logger().error(f"malformed /clock ignored: {exc!r}", throttle_duration_sec=1.0)
            return
        self._clock_src.append(src)
        self._clock_sim.append(sim)
        if len(self._clock_src) > _CLOCK_HISTORY:
            del self._clock_src[: _CLOCK_HISTORY // 2]
            del self._clock_sim[: _CLOCK_HISTORY // 2]
            self._clock_trimmed = True

    def _on_clock(self, data, info) -> None:
        self._add_clock((data, info))

    def _drain_clock(self) -> None:
        sub = self._clock_sub
        with sub.handle:
            while True:
                item = sub.handle.take_message(self._clock_type, True)
                if item is None:
                    return
                self._add_clock(item)

    def now_ns(self) -> int:
        if self.config.sim_time:
            return self._clock_sim[-1] if self._clock_sim else 0
        return time.time_ns()

    def _log_time(self, info) -> int:
        if not self.config.sim_time:
            t = int(info.get("received_timestamp", 0)) if isinstance(info, dict) else 0
            return t or time.time_ns()
        self._drain_clock()
        if not self._clock_src:
            return 0
        src = int(info.get("source_timestamp", 0)) if isinstance(info, dict) else 0
        i = bisect.bisect_right(self._clock_src, src) - 1 if src else len(self._clock_src) - 1
        if i < 0:  # published before the first /clock we know of
            return self._clock_sim[0] if self._clock_trimmed else 0
        return self._clock_sim[i]

    # ------------------------------------------------------------------ data
    def _on_message(self, topic: str, data: bytes, info) -> None:
        self._write(topic, data, info)
        # Take everything else that is waiting now, on every topic: one executor cycle costs
        # far more than a take, and a recorder that falls more than a writer's history
        # depth (10) behind loses messages.
        for name, sub in self._subs.items():
            try:
                with sub.handle:
                    while True:
                        item = sub.handle.take_message(sub.msg_type, True)
                        if item is None:
                            break
                        self._write(name, item[0], item[1])
            except Exception as exc:  # noqa: BLE001 - destroyed while shutting down
                self.errors += 1
                self.node.get_logger().error(f"{name}: {exc!r}", throttle_duration_sec=1.0)

    def _write(self, topic: str, data: bytes, info) -> None:
        try:
            t = self._log_time(info)
            self.bag.write(topic, data, t, t if self.config.sim_time else None)
            self.counts[topic] += 1
        except Exception as exc:  # noqa: BLE001 - never die on a message
            self.errors += 1
            self.node.get_logger().error(f"{topic}: {exc!r}", throttle_duration_sec=1.0)

    # ------------------------------------------------------------------ readiness, diagnostics
    def _check_ready(self) -> bool:
        return all(self._subs[t].get_publisher_count() >= 1 for t in self.required)

    def poll(self) -> float | None:
        if not self.ready and self._check_ready():
            self.ready = True
            self.node.get_logger().info("every required topic has a publisher: ready")
            self._publish_diagnostics(force=True)
        elif self.diag.due(now := self.now_ns(), level := dg.OK if self.ready else dg.STALE) or \
                now == 0 and self.diag.due_wall(level):
            # before a sim-time run starts its clock stands at 0: the status goes out every second
            # of wall time, as the plant's and the sensors' do. Sent once, a "ready" that kite-fly
            # missed (the full test suite's load, once) left the run waiting for the start timeout
            self._publish_diagnostics()
        return None

    def _publish_diagnostics(self, force: bool = False) -> None:
        level = dg.OK if self.ready else dg.STALE
        message = "recording" if self.ready else "waiting for publishers of the required topics"
        if self.errors:
            level, message = dg.WARN, f"recording; {self.errors} message(s) could not be written"
        held = self.bag.held_bytes
        if self.bag.failed:
            level, message = dg.ERROR, f"recording stopped: {self.bag.failed}"
        elif held and self.bag.flush_errors:  # in memory only: a kill now would lose it
            level, message = dg.ERROR, (f"chunks cannot be written to disk ({self.bag.last_flush_error}): {held} bytes "
                                        "held in memory, written when the disk takes them")
        elif self.bag.flush_errors:
            level, message = dg.WARN, (f"recording; {self.bag.flush_errors} chunk flush(es) failed (the last: "
                                       f"{self.bag.last_flush_error}), all written since")
        values = {"ready": self.ready, "messages": sum(self.counts.values()), "errors": self.errors,
                  "bad_clocks": self.bad_clocks, "flush_errors": self.bag.flush_errors, "held_bytes": held,
                  "bag": self.config.output}
        if not self.ready:
            values["missing"] = " ".join(t for t in self.required if self._subs[t].get_publisher_count() < 1)
        self.diag.publish(self.now_ns(), level, message, values)

    def run(self, executor) -> int:
        # batches: the bag does not need a wake-up per message (log times come from the DDS
        # source timestamps, the reader history is deep), the lockstep's critical path
        # needs the CPU
        spin(executor, lambda: bool(self.stop), self.poll, wait_s=0.1, batch_s=BATCH_S)
        # drain what is still in flight, then close the bag cleanly
        end = time.monotonic() + self.config.drain
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        return self.close()

    def close(self) -> int:
        """Close the bag; 0, or 1 when it could not be closed (said in the log, and the exit status)."""
        if not self.closed:
            self.closed = True
            try:
                self.bag.close()
            except OSError as exc:  # a disk still full: one line, and what is on disk is still a bag
                self.node.get_logger().error(
                    f"bag {self.config.output} not closed: {exc}; its chunks on disk are readable as a killed "
                    "writer's (kite_msgs_py.bag.recover makes it whole)")
                return 1
            self.node.get_logger().info(f"bag closed: {sum(self.counts.values())} messages in {self.config.output}")
        return 0


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kite-record", description="Record kitetrack topics to an MCAP bag "
                                "(rosbag2 layout). ROS arguments follow --ros-args.")
    p.add_argument("--out", help="bag directory to create (parameter ros.output)")
    p.add_argument("--topics", nargs="+", help="topics or groups (measurement, commands, telemetry, all, viz, "
                                               "actuator, fallback)")
    p.add_argument("--require", nargs="+", help="topics that need a publisher before the recorder reports ready")
    p.add_argument("--sim-time", action="store_true", help="log times from /clock (sim time)")
    p.add_argument("--drain", type=float, help="seconds to keep receiving after SIGINT/SIGTERM")
    p.add_argument("--actuator-message", choices=tuple(topics.ACTUATOR_MESSAGE_TYPES),
                   help="the type of actuator/command: the bridge's bridge.message (default multi_array)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Console script ``kite-record``."""
    own, ros = node_args(argv)
    cli = make_parser().parse_args(own)
    return run_node("kite-record", ["kite-record", *ros], lambda stop: Recorder(stop, cli), NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
