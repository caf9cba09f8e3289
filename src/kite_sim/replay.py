"""``kite-replay RUN_OR_BAG``: republish a recorded run with its recorded timing and ``/clock``.

Every message is published as recorded (the raw CDR bytes, no re-encoding), on its topic
with the contract's QoS, at wall time start + (log time − first log time) / rate; before the
messages of each log time ``/clock`` is set to that log time, so nodes with
``use_sim_time`` (a controller, a viewer) see the recorded sim time. A bag recorded by
``kite-fly`` therefore replays the measurement sets at their release times, each with its
sample stamp, as they drove the controller in the run.

Names are published relative to the replay node's namespace (``--ros-args -r __ns:=/kite2``
moves them): the contract topics by their contract names, the kite's other topics relative to
the kite's namespace in the bag, any other topic relative to the root (:func:`replay_name`).

A replay on the recorded timing gives a fresh controller the run's commands only while it
keeps up: one preempted for longer than ``measurement_timeout`` / R of wall time takes a
``/clock`` that far ahead of the sets still queued for it and acts as on a stale stream (a
held command, and different commands after it), as it would on a wall clock.
``--lockstep`` paces the replay by the controller instead, as kite-plant's lockstep does:
the messages of each log time go out once ``/clock`` has been acknowledged by its reliable
readers (the controller's with ``reliable_clock``), and after a log time that completes a
measurement set the replay waits for the controller's answer, the ``controller/reference``
stamped with the set's stamp, before it goes on. Then the commands are the run's however
slow or loaded the machine is, for a bag without gaps in the data: the bag holds no
``/clock``, so in a gap the controller sees no instant between two log times, and its
watchdog acts at fewer instants than in the run. ``--answer-timeout`` (5 s): a complete set
not answered by then (one the controller rejected) is counted, logged and passed; three in a
row end the replay (exit 1: the controller answers nothing, inactive?), and any at all make
its exit status 1::

    kite-controller --ros-args --params-file RUN/ros/params.yaml -p autostart:=true &   # a fresh controller, flying
    kite-replay RUN --topics measurement --lockstep                       # the run's commands again

(``autostart``: the controller's default is to wait unconfigured, and a run directory from
before that default holds none. ``RUN/ros/params.yaml`` is written by a ``--transport ros`` run; for an in-process run,
``kite-fly --config RUN/config.yaml --duration 0.1 --out /tmp/p`` writes the same file in
``/tmp/p/ros/``, or give the controller its parameters one by one.)

Options: ``--rate R`` (speed-up; 0 = as fast as possible; default 1, with ``--lockstep`` 0),
``--lockstep``, ``--answer-timeout S``, ``--topics`` (names or the
groups measurement, commands, telemetry, all; default every recorded topic), ``--no-clock``,
``--wait-subscribers N`` (wait until every replayed topic has N matched subscribers; with
``--lockstep`` at least 1, on ``/clock`` too),
``--start``/``--end`` (seconds of log time; a latched topic's last message before ``--start``,
the reference path, is replayed first), ``--namespace`` (the kite of a bag of several; the
others' contract topics are left out). Topics whose message type is not installed (a
driver's own) are left out with a warning, or refused when ``--topics`` names them. Exit
status 0 after the last message (1 with ``--lockstep`` when a set went unanswered), 128 +
the signal when SIGINT or SIGTERM stopped it.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from kite_msgs_py import qos, topics

from .nodes import StartupError, _import_type, node_args, run_node

__all__ = ["bag_path", "load_messages", "kite_filter", "replay_name", "effective_rate", "Replayer", "main"]

#: the replaying node's name
NODE_NAME = "kite_replay"

#: --lockstep: one wait for /clock's reliable readers to acknowledge an instant [ns]
_CLOCK_ACK_WAIT_NS = 250_000_000
#: --lockstep: sets with parts missing kept in mind, at most (the oldest is forgotten first)
_INCOMPLETE_SETS = 1000
#: --lockstep: give up waiting for /clock's acknowledgement after this long [ns], and then
#: publish without waiting for this long [s]
_CLOCK_ACK_MAX_NS = 30_000_000_000
_CLOCK_ACK_PAUSE_S = 5.0
#: --lockstep: this many complete sets in a row unanswered end the replay
_UNANSWERED_IN_A_ROW = 3


def bag_path(path: str | Path) -> Path:
    """The bag of a run directory, or the bag directory / .mcap file itself."""
    p = Path(path)
    if (p / "bag").exists():
        return p / "bag"
    if not p.exists():
        raise StartupError(f"{p} is neither a run directory, a bag directory nor an .mcap file")
    return p


def load_messages(path: str | Path, wanted: tuple[str, ...] | None = None, start_s: float | None = None,
                  end_s: float | None = None, namespace: str | None = None, notes: list[str] | None = None,
                  seen: dict | None = None):
    """The bag's messages in log-time order (also for a truncated bag), filtered: one kite's
    (:func:`kite_filter`, chosen from the whole bag), ``wanted`` topics, ``start_s``..``end_s``;
    only those are held in memory.
    ``notes`` (a list, when given) gets a line for a bag that was not closed, and for each
    damaged chunk a scan skipped: the replay is not the whole flight (it had said nothing).
    ``seen`` (a dict, when given) gets the bag's topics (``"topics"``, absolute) and the kite's
    namespace in it (``"kite"``, "" for the root), read once here."""
    from kite_msgs_py.bag import check_bag, is_complete, read_messages

    path = bag_path(path)
    try:  # a sqlite3 or file-compressed bag, an empty directory: one line saying so (it had said
        check_bag(path)  # "no messages to replay"; a review)
    except ValueError as exc:
        raise StartupError(str(exc)) from None
    from kite_msgs_py.bag import bag_topics

    damaged: list[str] = []
    exact = {t for t in wanted or () if t.startswith("/")}
    rel = {t for t in wanted or () if not t.startswith("/")}
    try:
        names = bag_topics(path)
        chosen, other_kite = kite_filter(names, namespace)
        # one pass, keeping only what is replayed: a bag with a camera topic had been held whole
        # (195 MB for a 155-MB bag; a review). --start and --end count from the bag's first
        # message of the kite's, whatever --topics keeps
        keep: dict[str, tuple[bool, bool]] = {}  # topic -> (counts for the bag's span, replayed)
        msgs, bag_start, bag_end = [], None, None
        for m in read_messages(path, damaged=damaged):
            counted, kept = keep.get(m.topic) or keep.setdefault(m.topic, _kept(m.topic, other_kite, exact, rel, wanted))
            if counted:
                t = m.log_time_ns
                bag_start = t if bag_start is None or t < bag_start else bag_start
                bag_end = t if bag_end is None or t > bag_end else bag_end
            if kept:
                msgs.append(m)
    except StartupError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged file: one line naming it, not a traceback
        raise StartupError(f"{path} is not a readable bag: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                           ) from None
    msgs.sort(key=lambda m: m.log_time_ns)
    if notes is not None:
        if not is_complete(path):
            end = f", up to log time {msgs[-1].log_time_ns} ns" if msgs else ""
            notes.append(f"{path} was not closed (its writer killed?): replaying the {len(msgs)} messages of its "
                         f"complete chunks{end}, perhaps not the whole flight")
        notes += [f"{path}: skipped {what}, damaged" for what in damaged]
    if seen is not None:  # for the replayed names, and --topics' check (not read a second time)
        seen.update(topics=names, kite=chosen or "")
    msgs = [m for m in msgs if m.topic != topics.CLOCK]
    if msgs and (start_s is not None or end_s is not None):
        t0 = bag_start
        lo = t0 + round((start_s or 0.0) * 1e9)
        hi = t0 + round(end_s * 1e9) if end_s is not None else None
        kept = [m for m in msgs if m.log_time_ns >= lo and (hi is None or m.log_time_ns <= hi)]
        # a latched topic (the reference path: published once, at the start) is state, not an
        # event: its last message before --start still holds at the start, so it is replayed first
        latched = {}
        for m in msgs:
            if m.log_time_ns < lo and _latched(m.topic):
                latched[m.topic] = m
        if latched and (kept or lo <= bag_end):  # a --start past the bag's end replays nothing
            first = kept[0].log_time_ns if kept else lo
            kept = [dataclasses.replace(m, log_time_ns=first) for m in latched.values()] + kept
        msgs = kept
    return msgs


def replay_name(topic: str, kite: str) -> str:
    """The name ``topic`` (a bag's, absolute) is replayed on, relative to the replay node's
    namespace: a contract topic's contract name; any other topic under the kite's namespace
    ``kite`` ("" for the root) relative to it; any other, relative to the root (``/clock`` and
    ``/diagnostics`` stay absolute)."""
    if topic in (topics.CLOCK, topics.DIAGNOSTICS):
        return topic
    ns, rel = topics.split_namespace(topic)
    if rel in topics.CONTRACT_NAMES:
        return rel
    if kite and topic.startswith(kite + "/"):
        return topic[len(kite) + 1:]
    return topic.lstrip("/")


def kite_filter(bag_topics, namespace: str | None):
    """(the kite's namespace or None, a predicate for another kite's topic): a bag of several
    kites (recorded under /kite1, /kite2, ...) would put both on the same topics, so one is
    chosen (``--namespace``, else the only one); the other kites' contract topics are left out,
    everything else is kept."""
    try:
        kite = topics.kite_namespace(set(bag_topics), namespace)
    except ValueError as exc:  # several kites and none chosen, or not the one chosen
        raise StartupError(str(exc)) from None
    def other_kite(topic: str) -> bool:
        if kite is None:  # no positions at all: nothing to choose between
            return False
        ns, rel = topics.split_namespace(topic)
        return ns != kite and rel in topics.CONTRACT_NAMES and topic not in (topics.DIAGNOSTICS, topics.CLOCK)  # shared

    return kite, other_kite


def _kept(topic: str, other_kite, exact: set, rel: set, wanted) -> tuple[bool, bool]:
    """(whether ``topic``'s messages count for the bag's span, whether they are replayed)."""
    counted = topic != topics.CLOCK and not other_kite(topic)
    return counted, counted and (not wanted or topic in exact or topics.split_namespace(topic)[1] in rel)


def _latched(topic: str) -> bool:
    """Whether ``topic`` (absolute, under any namespace) is transient local in the contract."""
    try:
        return qos.qos_spec(topics.split_namespace(topic)[1]).durability == "transient_local"
    except KeyError:  # not a contract topic
        return False


class Replayer:
    """The ``kite-replay`` node: publishes the loaded messages on their schedule."""

    def __init__(self, stop, args: argparse.Namespace) -> None:
        from geometry_msgs.msg import PointStamped
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock

        from .nodes.recorder import TOPIC_GROUPS, parse_topics, topic_items

        self.stop = stop
        self.args = args
        wanted = parse_topics(args.topics or [])
        notes: list[str] = []
        seen: dict = {}
        self.messages = load_messages(args.bag, wanted or None, args.start, args.end, args.namespace, notes, seen)
        if wanted:  # a name the bag does not have is a typo, not an empty selection
            recorded = seen["topics"] - {topics.CLOCK}
            names = recorded | {topics.split_namespace(t)[1] for t in recorded}
            unknown = [t for t in topic_items(args.topics) if t not in TOPIC_GROUPS and t not in names]
            if unknown:
                raise StartupError(f"--topics: {', '.join(repr(t) for t in unknown)} not in {args.bag} (groups: "
                                   f"{', '.join(TOPIC_GROUPS)}; recorded: {', '.join(sorted(recorded))})")
        if not self.messages:
            raise StartupError(f"no messages to replay in {args.bag}")
        types, untyped = {}, {}
        for m in self.messages:
            if m.topic not in types and m.topic not in untyped:
                try:
                    if m.encoding != "cdr":  # a ROS 1 channel: its bytes are no ROS 2 message (a review)
                        raise ValueError(f"{m.encoding} encoding")
                    types[m.topic] = _import_type(m.msgtype)
                except (ImportError, AttributeError, ValueError):  # a driver's own type, not installed here
                    untyped[m.topic] = m.msgtype if m.encoding == "cdr" else f"{m.msgtype}, {m.encoding}"
        asked = [t for t in untyped if t in (wanted or ()) or topics.split_namespace(t)[1] in (wanted or ())]
        if asked:
            raise StartupError(f"--topics: cannot replay {', '.join(f'{t} ({untyped[t]})' for t in asked)}: the "
                               "message type is not installed here")
        self.messages = [m for m in self.messages if m.topic in types]
        if not self.messages:
            raise StartupError(f"no messages to replay in {args.bag}: no recorded type is installed here "
                               f"({', '.join(sorted(set(untyped.values())))})")
        self.node = Node(NODE_NAME)
        for note in notes:
            self.node.get_logger().warning(note)
        if untyped:
            self.node.get_logger().warning(
                f"not replayed, their message types are not installed here: "
                f"{', '.join(f'{t} ({untyped[t]})' for t in sorted(untyped))}")
        self._pubs = {}
        kite = seen["kite"]  # as load_messages chose it over the whole bag
        for topic, msg_class in types.items():
            # relative again: `-r __ns:=/kite1` republishes a /kite1 bag under /kite1, the kite's
            # other topics too (a driver's /kite1/ins/temperature had become /kite1/kite1/...; a review)
            name = replay_name(topic, kite)
            try:
                profile = qos.qos_profile(name)
            except KeyError:
                profile = qos.qos_profile(topics.POSITION)  # not a contract topic: the data topics' QoS (reliable, deep)
            self._pubs[topic] = self.node.create_publisher(msg_class, name, profile)
        self._clock = None if args.no_clock else self.node.create_publisher(
            Clock, topics.CLOCK, qos.qos_profile(topics.CLOCK))
        self.published = 0
        self.answer_timeout = args.answer_timeout if args.answer_timeout is not None else 5.0  # [s]
        self.unanswered = 0  # --lockstep: complete sets the controller did not answer in --answer-timeout
        self._unanswered_in_a_row = 0
        self.clock_ack_timeouts = 0  # --lockstep: /clock acknowledgements that did not come in time
        self._clock_ack_pause_until = 0.0  # monotonic [s]: no /clock acknowledgement waits before it
        self.undecodable_parts = 0  # --lockstep: measurement parts whose header could not be read
        self._answers = None
        self._answered: set[int] = set()  # stamps of the answers taken and not yet waited for [ns]
        if args.lockstep:
            self._set_parts = {t: topics.split_namespace(t)[1] for t in types
                               if topics.split_namespace(t)[1] in topics.MEASUREMENT_TOPICS}
            missing = sorted(set(topics.MEASUREMENT_TOPICS) - set(self._set_parts.values()))
            echoed = [t for t in types if topics.split_namespace(t)[1] == topics.REFERENCE]
            if echoed:  # the replay would hear its own recorded answers
                raise StartupError(f"--lockstep waits for the controller's {topics.REFERENCE}, so it cannot replay "
                                   f"{echoed[0]} too (--topics measurement replays the set)")
            if missing:
                raise StartupError(f"--lockstep waits for the answer to each measurement set, but "
                                   f"{', '.join(missing)} {'is' if len(missing) == 1 else 'are'} not replayed (--topics measurement "
                                   "replays the set)")
            self._answers = self.node.create_subscription(
                PointStamped, topics.REFERENCE, self._on_answer, qos.qos_profile(topics.REFERENCE), raw=True)

    def _on_answer(self, data: bytes) -> None:
        from kite_msgs_py.cdr import stamp_from_cdr

        try:
            self._answered.add(stamp_from_cdr(data))
        except Exception:  # noqa: BLE001 - never die on a bad message; its set times out instead
            pass

    def _await_answer(self, executor, stamp: int) -> bool:
        """--lockstep: spin until the controller has answered the set stamped ``stamp`` [ns];
        False when --answer-timeout passed first (counted and logged) or a signal came."""
        deadline = time.monotonic() + self.answer_timeout
        while stamp not in self._answered:
            if self.stop:
                return False
            left = deadline - time.monotonic()
            if left <= 0.0:
                self.unanswered += 1
                self._unanswered_in_a_row += 1
                self.node.get_logger().warning(
                    f"the measurement set stamped {stamp} ns was not answered within {self.answer_timeout:g} s "
                    f"(rejected by the controller? see its log); going on ({self.unanswered} so far)",
                    throttle_duration_sec=1.0)
                return False
            executor.spin_once(timeout_sec=min(left, 0.05))
        self._answered = {a for a in self._answered if a > stamp}  # (older ones were never waited for)
        self._unanswered_in_a_row = 0
        return True

    def _await_clock_ack(self) -> None:
        """--lockstep: wait until /clock's reliable readers acknowledged the instant just
        published (as kite-plant does), in waits of 0.25 s (a signal is handled between
        them): a replay has no deadline, and a reader stopped for a while (the controller,
        a recorder of the replay) gets every instant. One that has not acknowledged within
        30 s (gone without a word: it stays matched for its 20-s lease) is counted and
        logged, and the waits pause for 5 s."""
        from .nodes import wait_acknowledged

        if time.monotonic() < self._clock_ack_pause_until:
            return
        if wait_acknowledged(self._clock, _CLOCK_ACK_WAIT_NS, _CLOCK_ACK_MAX_NS, lambda: bool(self.stop)) or self.stop:
            return
        self.clock_ack_timeouts += 1
        self._clock_ack_pause_until = time.monotonic() + _CLOCK_ACK_PAUSE_S
        self.node.get_logger().warning(
            f"a reader of /clock has not acknowledged it within {_CLOCK_ACK_MAX_NS * 1e-9:g} s (gone?): publishing "
            f"without waiting for it for {_CLOCK_ACK_PAUSE_S:g} s; meanwhile the controller may answer on an "
            f"older clock ({self.clock_ack_timeouts} so far)", throttle_duration_sec=1.0)

    def _part_stamp(self, data: bytes) -> int | None:
        """--lockstep: the header stamp of a measurement part [ns]; None (counted, logged) when
        the bytes cannot be read (a damaged hardware bag): such a part completes no set."""
        from kite_msgs_py.cdr import stamp_from_cdr

        try:
            return stamp_from_cdr(data)
        except Exception:  # noqa: BLE001 - one damaged message must not end the replay
            self.undecodable_parts += 1
            self.node.get_logger().warning(f"a measurement part's header could not be read; it completes no set "
                                           f"({self.undecodable_parts} so far)", throttle_duration_sec=1.0)
            return None

    def _subscribers_needed(self) -> int:
        """``--wait-subscribers``; with ``--lockstep`` at least 1: a part or ``/clock`` written
        before its reader matched is lost, yet counts as acknowledged."""
        return max(self.args.wait_subscribers, 1) if self.args.lockstep else self.args.wait_subscribers

    def _wait_for_subscribers(self, executor) -> bool:
        """Wait for ``--wait-subscribers`` on every topic; False when a signal came meanwhile."""
        need = self._subscribers_needed()
        lockstep = self.args.lockstep  # (which refuses --no-clock: self._clock is there)
        if need <= 0:
            return True
        waited = dict(self._pubs)
        if lockstep:
            waited[topics.CLOCK] = self._clock
        deadline = time.monotonic() + self.args.wait_timeout
        while (any(p.get_subscription_count() < need for p in waited.values())
               or (lockstep and self._answers.get_publisher_count() < 1)):
            if self.stop:
                return False
            if time.monotonic() > deadline:
                missing = [t for t, p in waited.items() if p.get_subscription_count() < need]
                if missing:
                    raise StartupError(f"no {need} subscriber(s) on {', '.join(missing)} within "
                                       f"{self.args.wait_timeout:g} s")
                raise StartupError(f"--lockstep: no controller publishing {self._answers.topic_name} within "
                                   f"{self.args.wait_timeout:g} s")
            executor.spin_once(timeout_sec=0.05)
        if lockstep and not self._reliable_clock_readers(executor):
            self.node.get_logger().warning(
                "--lockstep: no reliable reader of /clock (kite-controller's reliable_clock:=true, as the run's "
                "parameters file sets it): the replay cannot wait for the controller to hold each instant, and "
                "sets may be answered on an older clock")
        time.sleep(0.2)  # matched on both sides
        return True

    def _reliable_clock_readers(self, executor, wait_s: float = 2.0) -> int:
        """How many reliable readers /clock has, waiting up to ``wait_s`` for one (the
        controller's reliable reader may match after its best-effort TimeSource reader)."""
        from rclpy.qos import ReliabilityPolicy

        deadline = time.monotonic() + wait_s
        while True:
            n = sum(1 for e in self.node.get_subscriptions_info_by_topic(topics.CLOCK)
                    if e.qos_profile.reliability == ReliabilityPolicy.RELIABLE)
            if n or time.monotonic() >= deadline or self.stop:
                return n
            executor.spin_once(timeout_sec=0.05)

    def _interrupted(self) -> int:
        """Say how far the replay got; the exit status of a stopping signal, 128 + its number."""
        self.node.get_logger().warning(f"interrupted after {self.published} of {len(self.messages)} messages")
        return 128 + int(self.stop.signal)

    def run(self, executor) -> int:
        from rclpy.duration import Duration

        from kite_msgs_py import conversions as cv

        rate = effective_rate(self.args)
        t0 = self.messages[0].log_time_ns
        span = (self.messages[-1].log_time_ns - t0) * 1e-9
        need = self._subscribers_needed()
        lockstep = self.args.lockstep
        self.node.get_logger().info(
            f"replaying {len(self.messages)} messages on {len(self._pubs)} topics ({span:.3f} s of log time, "
            f"{f'rate {rate:g}' if rate > 0 else 'as fast as possible'}"
            f"{', each set once the one before is answered' if lockstep else ''})"
            + (f" once each has {need} subscriber(s)" if need > 0 else ""))
        if not self._wait_for_subscribers(executor):
            return self._interrupted()
        parts: dict[int, set[str]] = {}  # --lockstep: the parts published of each set not yet complete
        completed: list[int] = []  # --lockstep: stamps of the sets the last log time completed
        wall0 = time.monotonic()
        last_clock = None
        for m in self.messages:
            if self.stop:
                return self._interrupted()
            if m.log_time_ns != last_clock:  # the log time before is over: its sets answered first
                if (code := self._await_answers(executor, completed)) is not None:
                    return code
                completed.clear()
            if rate > 0:
                due = wall0 + (m.log_time_ns - t0) * 1e-9 / rate
                while not self.stop and (wait := due - time.monotonic()) > 0:
                    executor.spin_once(timeout_sec=min(wait, 0.05))
                if self.stop:
                    return self._interrupted()
            if self._clock is not None and m.log_time_ns != last_clock:
                self._clock.publish(cv.cdr_clock(m.log_time_ns))
                if lockstep:  # the instant before its messages, at every reliable reader (as kite-plant)
                    self._await_clock_ack()
                    if self.stop:
                        return self._interrupted()
            last_clock = m.log_time_ns
            self._pubs[m.topic].publish(m.data)
            self.published += 1
            part = self._set_parts.get(m.topic) if lockstep else None
            stamp = self._part_stamp(m.data) if part is not None else None
            if stamp is not None:
                have = parts.setdefault(stamp, set())
                have.add(part)
                if len(have) == len(topics.MEASUREMENT_TOPICS):
                    del parts[stamp]
                    completed.append(stamp)
                elif len(parts) > _INCOMPLETE_SETS:  # parts lost (a hardware bag): those sets never complete
                    del parts[min(parts)]
        if (code := self._await_answers(executor, completed)) is not None:
            return code
        if self.stop:
            return self._interrupted()
        # the tail reaches its subscribers: 2 s in all (a subscriber gone stays matched, and acks
        # nothing, until its lease ends; one wait per publisher had taken 2 s each)
        end = time.monotonic() + 2.0
        for p in [*self._pubs.values(), *([self._clock] if self._clock is not None else [])]:
            p.wait_for_all_acked(Duration(nanoseconds=round(max(0.0, end - time.monotonic()) * 1e9)))
        self.node.get_logger().info(
            f"replayed {self.published} messages ({span:.3f} s of log time)"
            + (f"; /clock acknowledgements timed out: {self.clock_ack_timeouts}, unreadable parts: "
               f"{self.undecodable_parts}" if lockstep else ""))
        if self.unanswered:
            self.node.get_logger().error(f"{self.unanswered} complete measurement set(s) were not answered within "
                                         f"--answer-timeout {self.answer_timeout:g} s")
            return 1
        return 0

    def _await_answers(self, executor, stamps: list[int]) -> int | None:
        """--lockstep: the answers to the sets ``stamps`` (completed at one log time), in stamp
        order; the exit status when the replay ends here (a signal, or
        ``_UNANSWERED_IN_A_ROW`` sets unanswered), else None."""
        for stamp in sorted(stamps):
            if not self._await_answer(executor, stamp) and self.stop:
                return self._interrupted()
            if self._unanswered_in_a_row >= _UNANSWERED_IN_A_ROW:
                return self._no_answers()
        return None

    def _no_answers(self) -> int:
        self.node.get_logger().error(
            f"the controller answered none of the last {_UNANSWERED_IN_A_ROW} complete measurement sets within "
            f"--answer-timeout {self.answer_timeout:g} s (is it active, on this namespace and ROS_DOMAIN_ID, "
            f"on the replay's /clock? see its log): stopped after {self.published} of {len(self.messages)} messages")
        return 1


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kite-replay", description="Republish a recorded kitetrack bag with its "
                                "recorded timing and /clock. ROS arguments follow --ros-args.")
    p.add_argument("bag", metavar="RUN_OR_BAG", help="run directory, bag directory or .mcap file")
    p.add_argument("--rate", type=float, default=None,
                   help="speed-up factor (0: as fast as possible; default 1, with --lockstep 0)")
    p.add_argument("--lockstep", action="store_true",
                   help="pace by the controller: each log time once /clock is acknowledged, and after each "
                        "complete measurement set its answer (controller/reference with its stamp) first")
    p.add_argument("--answer-timeout", type=float, default=None, metavar="S",
                   help="--lockstep: how long to wait for an answer before going on [s] (default 5)")
    p.add_argument("--topics", nargs="+", help="topics or groups (measurement, commands, telemetry, all: the recorded contract topics; default: every topic of the bag, the view's too)")
    p.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    p.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                   help="wait until every replayed topic has N matched subscribers")
    p.add_argument("--wait-timeout", type=float, default=30.0, metavar="S",
                   help="how long to wait for them [s] (default 30)")
    p.add_argument("--start", type=float, metavar="S", help="skip the first S seconds of log time")
    p.add_argument("--end", type=float, metavar="S", help="stop after S seconds of log time")
    p.add_argument("--namespace", metavar="NS", help="the kite to replay from a bag of several (/kite1, ...); "
                   "default: the only one")
    return p


def effective_rate(args: argparse.Namespace) -> float:
    """The speed-up the replay runs at: ``--rate``, else 1 (0, paced by the answers alone, with ``--lockstep``)."""
    if args.rate is not None:
        return args.rate
    return 0.0 if args.lockstep else 1.0


def option_error(args: argparse.Namespace) -> str | None:
    """Why these options cannot replay anything (one line naming the option and its range), or None."""
    import math

    def bad(value, ok):
        return value is not None and not (math.isfinite(value) and ok(value))

    if bad(args.rate, lambda v: v >= 0.0):
        return f"--rate = {args.rate!r} is out of range: must be >= 0 and finite (0: as fast as possible)"
    for name in ("start", "end"):
        if bad(getattr(args, name), lambda v: v >= 0.0):
            return f"--{name} = {getattr(args, name)!r} is out of range: must be >= 0 and finite [s of log time]"
    if args.start is not None and args.end is not None and not args.end > args.start:
        return f"--end = {args.end!r} is out of range: must be > --start = {args.start!r} [s]"
    if bad(args.answer_timeout, lambda v: v > 0.0):
        return f"--answer-timeout = {args.answer_timeout!r} is out of range: must be > 0 and finite [s]"
    if args.answer_timeout is not None and not args.lockstep:
        return "--answer-timeout is for --lockstep: without it the replay waits for no answer"
    if args.lockstep and args.no_clock:
        return "--lockstep with --no-clock: the controller answers each set at its log time on the replay's /clock"
    if bad(args.wait_timeout, lambda v: v > 0.0):
        return f"--wait-timeout = {args.wait_timeout!r} is out of range: must be > 0 and finite [s]"
    if args.wait_subscribers < 0:
        return f"--wait-subscribers = {args.wait_subscribers!r} is out of range: must be >= 0"
    return None


def main(argv: list[str] | None = None) -> int:
    """Console script ``kite-replay``."""
    own, ros = node_args(argv)
    args = make_parser().parse_args(own)
    why = option_error(args)
    if why is not None:
        print(f"kite-replay: error: {why}", file=sys.stderr, flush=True)
        return 2
    return run_node("kite-replay", ["kite-replay", *ros], lambda stop: Replayer(stop, args), NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
