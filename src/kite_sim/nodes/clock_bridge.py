"""``kite-clock-bridge``: kite-controller on the wall clock, as it flies hardware, against the
simulated graph paced to the wall clock (``kite-fly --realtime --wall-clock``).

The simulated graph stamps everything in sim time, which starts at 0 (its ``/clock``). A
controller on the wall clock (``use_sim_time`` false) drops measurement parts stamped more
than ``measurement_timeout`` behind its clock (``stamp_check``) and runs its watchdog on a
wall timer, so it cannot fly those stamps. This node sits between the two: kite-controller
runs in the namespace :data:`~kite_msgs_py.topics.HIL_NAMESPACE` with its ``/diagnostics``
remapped to :data:`~kite_msgs_py.topics.HIL_DIAGNOSTICS`, and the bridge

* forwards the five measurement topics of the graph into that namespace with every stamp
  moved by the **origin**, the wall time [ns] at which the plant's sim time 0 went out: the
  first ``/clock`` message's publish time (its writer's source timestamp, on this machine's
  clock; its arrival where the middleware gives none) minus its value (the plant publishes
  ``/clock`` for t = 0 as it starts pacing, before anything of that instant), so a set
  reaches the controller as old as the sensors' latency made it;
* returns the controller's answers to the graph with the origin taken off again: the
  reference, the tracking and weights telemetry, the latched reference path, its
  diagnostics (stamps), and the steering (unstamped, as it is).

The map is in integer nanoseconds, so an answer's stamp comes back as the stamp of the set it
answers, and the bag, the summary and every tool downstream see the ordinary sim-time run.
The graph-side ends of a topic are created once the controller's end exists (the measurement
subscriptions once the controller subscribes to all five, an answer's publisher once the
controller's writer of it has matched the bridge's reader): the graph's readiness checks (the
sensors' subscribers, the plant's "controller matched") then wait for the controller itself,
not for this node.

It adds two hops to each round trip (~1 ms each on one machine). It is also the link between
the kite and its ground controller: with ``link.outage`` (``'START:END'`` [s of sim time],
``kite-fly --link-outage``) it forwards no measurement part and returns no steering command or
stamped telemetry while the graph's sim time (its newest ``/clock``) is in that span, as a
radio link lost would (the controller's diagnostics and latched reference path still pass: the
operator's view, not the loop); the kite's computer, kite-actuator-bridge and a fallback
controller in the graph, flies on. Its own status goes to
``/diagnostics`` as ``kitetrack/clock_bridge`` (origin, messages each way and lost to the
outage, the largest age a forwarded set had on arrival; WARN while the link is down).
Parameters: ``link.outage`` (default '': none), ``link.reliable_clock`` (default false: its
``/clock`` reader best effort; kite-fly sets it true with an outage, so that the plant waits
for it at the release instants); ``use_sim_time`` must stay false.
"""

from __future__ import annotations

import dataclasses
import sys

from kite_msgs_py import conversions as cv
from kite_msgs_py import diagnostics as dg
from kite_msgs_py import qos, topics
from kite_msgs_py.cdr import restamped, stamp_from_cdr
from kite_msgs_py.config import Config, param
from kite_sim.config import LINK_LOST, link_loses, parse_link_outage

from . import NODE_OPTIONS, Diagnostics, StartupError, _import_type, declare_config, node_main, spin

#: a /clock this far behind the newest is a sim that started over [ns]
RESTART_BACK_NS = 1_000_000_000

__all__ = ["NODE_NAME", "LinkConfig", "ClockBridgeNode", "main"]

NODE_NAME = "kite_clock_bridge"
#: the controller's answers that carry a header stamp, returned with the origin taken off
_STAMPED_ANSWERS = (topics.REFERENCE, topics.TRACKING, topics.WEIGHTS)
#: what a link outage loses of the controller's answers (its status and latched path still pass)
_LOST_ANSWERS = (*_STAMPED_ANSWERS, topics.STEERING)


@dataclasses.dataclass(frozen=True)
class LinkConfig(Config):
    """The link between the kite (the graph) and the ground controller (parameters ``link.*``)."""

    section = "link"
    outage: str = param("", doc="'START:END' [s of sim time]: no set forwarded, no answer returned while the graph's "
                                "sim time is in it (a lost radio link; kite-fly --link-outage); '': none")
    lost: str = param("both", choices=LINK_LOST,
                      doc="what the outage loses: both ways; data, the measurement parts to the controller only; "
                          "commands, its answers to the graph only (its steering and stamped telemetry)")
    reliable_clock: bool = param(False, doc="read /clock reliable (not best effort): kite-plant then waits for this reader "
                                            "to have each release instant's /clock before the sets go out, so the "
                                            "link's time is the release's (kite-fly sets it with an outage); false "
                                            "matches a best-effort /clock too (a bag player's)")

    def check(self) -> None:
        self.outage_ns  # (one line when malformed)

    @property
    def outage_ns(self) -> tuple[int, int] | None:
        """(start, end) of ``outage`` [ns of sim time], None for none."""
        return parse_link_outage(self.outage, "link.outage")


class ClockBridgeNode:
    """The ``kite-clock-bridge`` node (see the module docstring)."""

    def __init__(self, stop, node=None) -> None:
        from rclpy.node import Node

        self.stop = stop
        self.node = node or Node(NODE_NAME, **NODE_OPTIONS)
        n = self.node
        if n.get_parameter("use_sim_time").value:
            raise StartupError("use_sim_time must be false: the bridge maps sim time to this node's wall clock")
        self.link: LinkConfig = declare_config(n, {"link": LinkConfig})["link"]
        self._outage_ns = self.link.outage_ns
        self.origin_ns: int | None = None
        self._origin_from_set = False  # taken from a set before any /clock: the first /clock's replaces it
        self._back_clocks = 0  # /clocks in a row more than RESTART_BACK_NS behind the newest
        self.sim_now_ns = 0
        self._newest_part_ns = 0  # the newest measurement part's stamp [ns of sim time]
        self.counters = {"forwarded": 0, "returned": 0, "bad_messages": 0, "set_age_ms_max": 0.0,
                         "clock_restarts": 0, "lost_parts": 0, "lost_answers": 0,
                         "lost_commands": 0}
        self._types = {t: _import_type(topics.message_type(t)) for t in (*topics.MEASUREMENT_TOPICS, *_STAMPED_ANSWERS,
                                                      topics.STEERING, topics.REFERENCE_PATH, topics.DIAGNOSTICS)}
        hil = topics.HIL_NAMESPACE
        # controller side: its inputs published now (it matches them), its outputs read now
        self._to_controller = {t: n.create_publisher(self._types[t], topics.absolute(t, hil), qos.qos_profile(t))
                               for t in topics.MEASUREMENT_TOPICS}
        self._to_graph: dict[str, object] = {}
        self._from_graph: list = []
        self._from_controller = {
            t: n.create_subscription(self._types[t], topics.absolute(t, hil), self._returner(t), qos.qos_profile(t),
                                     raw=True) for t in (*_STAMPED_ANSWERS, topics.STEERING, topics.REFERENCE_PATH)}
        self._from_controller[topics.DIAGNOSTICS] = n.create_subscription(
            self._types[topics.DIAGNOSTICS], topics.HIL_DIAGNOSTICS, self._returner(topics.DIAGNOSTICS),
            qos.qos_profile(topics.DIAGNOSTICS), raw=True)
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        # best effort, as kite-controller's own /clock reader: it matches a reliable /clock (the
        # plant's) and a best-effort one (a bag player's) alike; any /clock gives the origin. With
        # link.reliable_clock the plant waits for it at the release instants (a set's parts had
        # overtaken their instant's /clock here, and with a sensor latency a part's stamp is no
        # release instant: the link was cut by the wrong time; a review)
        n.create_subscription(Clock, topics.CLOCK, self._on_clock,
                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE if self.link.reliable_clock
                                         else ReliabilityPolicy.BEST_EFFORT), raw=True)
        self.diag = Diagnostics(n, "clock_bridge")
        self._pending_path: bytes | None = None
        n.get_logger().info(f"kite-clock-bridge: the graph's sim time <-> the wall clock of {hil}/kite_controller")

    # ------------------------------------------------------------------ the map
    @property
    def link_down(self) -> bool:
        """Whether the graph's sim time is in ``link.outage``: the newest /clock, or the newest
        part's stamp if later. This reader of /clock is best effort and the plant waits for no
        acknowledgement of it, so a set's parts can overtake their instant's /clock: by /clock
        alone the first set after the outage had been lost (the plant then waits for its
        answer in vain) and, on a late /clock, the last set before it forwarded (a review)."""
        o = self._outage_ns
        return o is not None and o[0] <= max(self.sim_now_ns, self._newest_part_ns) < o[1]

    def _wall_now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def _on_clock(self, data: bytes, info) -> None:  # two parameters: rclpy passes the message info
        try:
            clock_ns = stamp_from_cdr(data)  # rosgraph_msgs/Clock is one Time: at the header's place
        except Exception:  # noqa: BLE001 - never die on a bad message
            self.counters["bad_messages"] += 1
            return
        # the plant's publish time (its writer's source timestamp, this machine's clock), so a
        # late callback here does not shift every stamp; the arrival where there is none
        sent = int(info.get("source_timestamp", 0)) if isinstance(info, dict) else 0
        source = "the first /clock's publish time" if sent else "the first /clock's arrival"
        if self.origin_ns is None or self._origin_from_set:
            self._set_origin((sent or self._wall_now_ns()) - clock_ns, source)
        elif clock_ns < self.sim_now_ns - RESTART_BACK_NS:
            # the sim clock started over (a plant restarted, a second run, a bag looped): the old
            # origin put every set in the past by the time flown, the controller's stamp_check
            # dropped them all and this status said OK (a review). Two in a row, so that a second
            # /clock source in the domain (a bag player beside the plant) does not flip it back
            # and forth at the /clock rate
            self._back_clocks += 1
            if self._back_clocks < 2:
                return
            self.counters["clock_restarts"] += 1
            back = (self.sim_now_ns - clock_ns) * 1e-9
            self.node.get_logger().warning(f"/clock went back {back:.3g} s: the sim restarted; the origin moves",
                                           throttle_duration_sec=1.0)
            self._set_origin((sent or self._wall_now_ns()) - clock_ns, f"/clock after it went back {back:.3g} s")
            self.sim_now_ns = clock_ns
            self._newest_part_ns = 0
            self._back_clocks = 0
            return
        self._back_clocks = 0
        self.sim_now_ns = max(self.sim_now_ns, clock_ns)

    def _set_origin(self, origin_ns: int, source: str, from_set: bool = False) -> None:
        self.origin_ns = origin_ns
        self._origin_from_set = from_set
        self.node.get_logger().info(f"origin {origin_ns} ns (wall time of sim time 0, from {source})")
        self._return_pending_path()

    def _forwarder(self, topic: str):
        pub = self._to_controller[topic]

        def forward(data: bytes) -> None:
            try:
                stamp = stamp_from_cdr(data)
            except Exception:  # noqa: BLE001
                self.counters["bad_messages"] += 1
                return
            if self.sim_now_ns < stamp <= self.sim_now_ns + RESTART_BACK_NS:
                # (ahead of a late /clock; not an old run's part nor a foreign stamp far ahead)
                self._newest_part_ns = max(self._newest_part_ns, stamp)
            if self.link_down and link_loses(self.link.lost, "data"):
                self.counters["lost_parts"] += 1
                return
            try:
                now = self._wall_now_ns()
                if self.origin_ns is None:  # a set before the first /clock: as fresh as it can be, until a /clock
                    self._set_origin(now - stamp, f"{topics.absolute(topic)} before any /clock", from_set=True)
                out = restamped(data, self.origin_ns)
            except Exception:  # noqa: BLE001
                self.counters["bad_messages"] += 1
                return
            pub.publish(out)
            self.counters["forwarded"] += 1
            age_ms = (now - stamp - self.origin_ns) * 1e-6
            if age_ms > self.counters["set_age_ms_max"]:
                self.counters["set_age_ms_max"] = age_ms

        return forward

    def _returner(self, topic: str):
        def give_back(data: bytes) -> None:
            pub = self._to_graph.get(topic)
            if topic == topics.REFERENCE_PATH:  # latched: the newest waits for the origin and its publisher
                self._pending_path = data
                self._return_pending_path()
                return
            if pub is None:
                return
            if topic in _LOST_ANSWERS and self.link_down and link_loses(self.link.lost, "commands"):
                self.counters["lost_answers"] += 1  # (its commands among them, counted apart too)
                self.counters["lost_commands"] += topic == topics.STEERING
                return
            try:
                if topic == topics.STEERING:  # unstamped
                    out = data
                else:  # before the origin is known (the controller's start-up diagnostics): sim time 0
                    out = restamped(data, -(self.origin_ns if self.origin_ns is not None else stamp_from_cdr(data)))
            except Exception:  # noqa: BLE001
                self.counters["bad_messages"] += 1
                return
            pub.publish(out)
            self.counters["returned"] += 1

        return give_back

    def _return_pending_path(self) -> None:
        """The newest reference path (nav_msgs/Path: a stamp in its header and in each pose's),
        once the origin and the graph-side publisher are there."""
        from rclpy.serialization import deserialize_message

        pub = self._to_graph.get(topics.REFERENCE_PATH)
        if self._pending_path is None or pub is None or self.origin_ns is None:
            return
        data, self._pending_path = self._pending_path, None
        try:
            path = deserialize_message(data, self._types[topics.REFERENCE_PATH])
            for header in (path.header, *(pose.header for pose in path.poses)):
                header.stamp = cv.time_from_ns(max(0, cv.ns_from_time(header.stamp) - self.origin_ns))
        except Exception:  # noqa: BLE001
            self.counters["bad_messages"] += 1
            return
        pub.publish(path)
        self.counters["returned"] += 1

    # ------------------------------------------------------------------ connecting, status
    def _connect(self) -> None:
        """Create the graph-side end of each topic once the controller's end has matched ours
        (its writer to our reader: from then on nothing it sends is lost to us)."""
        n = self.node
        for t, sub in self._from_controller.items():
            if t not in self._to_graph and sub.get_publisher_count() > 0:
                self._to_graph[t] = n.create_publisher(self._types[t], t, qos.qos_profile(t))
        self._return_pending_path()
        if not self._from_graph and all(p.get_subscription_count() > 0 for p in self._to_controller.values()):
            self._from_graph = [n.create_subscription(self._types[t], t, self._forwarder(t), qos.qos_profile(t),
                                                      raw=True) for t in topics.MEASUREMENT_TOPICS]
            n.get_logger().info("the controller subscribes to every measurement topic: forwarding them")

    def _publish_diagnostics(self) -> None:
        connected = bool(self._from_graph)
        level = dg.OK if connected else dg.STALE
        message = "bridging" if connected else "waiting for the controller's subscriptions"
        if connected and self.counters["clock_restarts"]:
            message += f" (the sim clock restarted {self.counters['clock_restarts']} time(s); the origin moved with it)"
        if connected and self.link_down:  # (simulated: what the operator would see of a lost link)
            # (the counts in the values: a message that changed with them would go out every poll)
            level, message = dg.WARN, {
                "both": f"link down (link.outage {self.link.outage} s of sim time): no set forwarded, no answer returned",
                "data": f"link down one way (link.outage {self.link.outage} s of sim time): no set forwarded",
                "commands": f"link down one way (link.outage {self.link.outage} s of sim time): no answer returned",
            }[self.link.lost]
        if self.diag.due(self.sim_now_ns, level, message) or (not connected and self.diag.due_wall(level)):
            self.diag.publish(self.sim_now_ns, level, message, {
                "origin_ns": self.origin_ns if self.origin_ns is not None else "",
                "connected_topics": len(self._to_graph), **self.counters})

    def poll(self) -> float | None:
        if not self._from_graph or len(self._to_graph) < len(self._from_controller):
            self._connect()
        self._publish_diagnostics()
        return 0.05

    def run(self, executor) -> int:
        spin(executor, lambda: bool(self.stop), self.poll)
        # its counts as they end (the lost ones of an outage that ran to the run's end among
        # them), for the bag and kite-fly's summary: the periodic reports are up to 1 s old
        self.diag.publish(self.sim_now_ns, dg.OK, "stopped", {
            "origin_ns": self.origin_ns if self.origin_ns is not None else "",
            "connected_topics": len(self._to_graph), **self.counters})
        self.diag.flush(1.0)
        c = self.counters
        lost = f", {c['lost_parts']} parts and {c['lost_answers']} answers lost to the link's outage" \
            if self._outage_ns is not None else ""
        self.node.get_logger().info(f"stopped: {c['forwarded']} measurement messages forwarded, {c['returned']} "
                                    f"answers returned{lost}, largest set age on arrival {c['set_age_ms_max']:.1f} ms")
        return 0


def main(argv: list[str] | None = None) -> int:
    """Console script ``kite-clock-bridge`` (``--ros-args --params-file run.yaml``)."""
    return node_main("kite-clock-bridge", __doc__, argv, ClockBridgeNode, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
