"""``kite-actuator-bridge``: ``kite/steering`` → the steering actuator's command, with a
fail-safe of its own when the commands stop (a controller, its machine or the link gone).

Run it on the kite's computer beside the actuator's driver, in the kite's namespace. It reads
``kite/steering`` (std_msgs/Float64 [rad]; best effort, keep-last 1, which the controller's
reliable publisher matches: only the newest command counts, and no backlog of old ones is
delivered after a link outage) and publishes each command on
``actuator/command`` in the actuator's units, ``bridge.offset + bridge.scale·u`` after u is
clipped to ±``bridge.steering_limit``: std_msgs/Float64MultiArray of one value, the input of
ros2_control's ``forward_command_controller`` (remap it: ``-r
actuator/command:=steering_controller/commands``, relative: the kite's namespace), or std_msgs/Float64 (``bridge.message:
float64``). Reliable, keep-last 10, volatile: a reliable or best-effort reader matches.

It also reads ``kite/steering_fallback`` (the same QoS), the commands of a fallback controller
on the kite's computer (``kite-controller --role fallback``, in hot standby on the kite's own
data): with no ``kite/steering`` for ``bridge.command_timeout`` (the steady clock: the wall's,
whatever the node's clock), once ``kite/steering`` has been heard (or with
``bridge.fallback_at_start``), it flies those instead, ramped to from where the actuator was at
``bridge.neutral_rate``, and back to ``kite/steering`` the same way once it has come again for
``bridge.handback_delay`` with no gap over ``bridge.handback_max_gap`` (at once if the fallback
falls silent); at each such change at most ``neutral_rate × command_period`` at once; neutral
does not save a kite flying crosswind (``kite_msgs_py.actuator``). With neither (the fallback's
commands older than ``bridge.fallback_timeout``, or none) it takes the actuator to neutral itself, ramped at ``bridge.neutral_rate`` to
``offset`` (``bridge.on_timeout: hold`` keeps the last command), sent ``bridge.output_rate``
times a second until commands come again, and then moves the actuator back to them at the
same rate; before the first command it sends nothing (the actuator's own default applies). A
non-finite command is refused and counted, never sent. A SIGHUP (the terminal or SSH session
it was started from closed) is logged and the bridge runs on; stopped by SIGINT or SIGTERM
with the actuator off neutral, it sends one neutral command on its way out. The map and the
fail-safe are :class:`kite_msgs_py.actuator.SteeringBridge`'s, tested without ROS; this node
is glue.

Its status goes to ``/diagnostics`` as ``kitetrack/actuator_bridge`` once a second and at
once on a change of state: OK waiting for the first command (before a flight) and while
forwarding (saying so when a fallback stands by); ERROR while it flies the fallback's commands;
WARN when a fallback heard before has gone silent while it forwards; WARN for refused or clipped commands since the last report, while ramping to the
commands (at the start, or after the fail-safe), and once the fail-safe has the actuator at
neutral (what a deactivated controller leaves too, so that a pre-flight check after a
hand-back does not fail on it); ERROR while the fail-safe ramps, while it holds (``on_timeout:
hold``: a check after a hand-back fails then), and while nothing subscribes ``actuator/command``
(no actuator listens: ``kite-operator check`` fails on it); WARN as it stops; with the counts (received, forwarded, clipped,
refused_nonfinite, timeouts, failsafe_commands, fallback_received, fallback_forwarded,
fallback_takeovers), the state, the output's subscribers, the last commands' ages and the last
value sent.
Parameters: ``bridge.<field>`` of :class:`~kite_msgs_py.actuator.ActuatorBridgeConfig`, read at
start-up (a bad value ends the node with one line, exit status 2); docs/hardware.md, section 3.
"""

from __future__ import annotations

import sys

from kite_msgs_py import diagnostics as dg
from kite_msgs_py import qos, topics
from kite_msgs_py.actuator import ActuatorBridgeConfig, SteeringBridge

from . import (NODE_OPTIONS, Diagnostics, _import_type, declare_config, keep_running_on_hangup, monotonic_ns, node_main,
               spin, wait_acknowledged)

__all__ = ["NODE_NAME", "ActuatorBridgeNode", "main"]

NODE_NAME = "kite_actuator_bridge"
REPORT_PERIOD_NS = 1_000_000_000  #: /diagnostics once a second


class ActuatorBridgeNode:
    """The ``kite-actuator-bridge`` node (see the module docstring)."""

    def __init__(self, stop, node=None) -> None:
        from rclpy.node import Node

        self.stop = stop
        self.node = n = node or Node(NODE_NAME, **NODE_OPTIONS)
        self.config: ActuatorBridgeConfig = declare_config(n, {"bridge": ActuatorBridgeConfig})["bridge"]
        self.bridge = SteeringBridge(self.config)
        self.bad_messages = 0  # messages that raised while read (never fatal)
        multi = self.config.message == "multi_array"
        self._type = _import_type("std_msgs/msg/Float64MultiArray" if multi else "std_msgs/msg/Float64")
        self._multi = multi
        self._pub = n.create_publisher(self._type, topics.ACTUATOR_COMMAND, qos.qos_profile(topics.ACTUATOR_COMMAND))
        # best effort, keep-last 1 (matches the controller's reliable publisher): only the newest
        # command counts, and after a link outage a reliable reader had been handed the
        # controller's backlog of old commands, each forwarded as if new (a review)
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        newest = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=DurabilityPolicy.VOLATILE)
        self._sub = n.create_subscription(_import_type(topics.message_type(topics.STEERING)), topics.STEERING,
                                          self._on_steering, newest)
        self._sub_fallback = n.create_subscription(_import_type(topics.message_type(topics.STEERING_FALLBACK)),
                                                   topics.STEERING_FALLBACK, self._on_fallback, newest)
        # the terminal (an SSH session to the kite) closing must not take the fail-safe away
        keep_running_on_hangup(n, "bridging on")
        self.diag = Diagnostics(n, "actuator_bridge")
        self._reported = dict(self.bridge.counters)
        self._last_report_ns: int | None = None
        self._state_reported: str | None = None  # the bridge's state at the last report
        c = self.config
        n.get_logger().info(
            f"kite-actuator-bridge: {n.resolve_topic_name(topics.STEERING)} -> "
            f"{n.resolve_topic_name(topics.ACTUATOR_COMMAND)} ({'Float64MultiArray' if multi else 'Float64'}) as "
            f"{c.offset:g} + {c.scale:g}·u, |u| <= {c.steering_limit:g} rad; no command for {c.command_timeout:g} s: "
            f"{n.resolve_topic_name(topics.STEERING_FALLBACK)}'s, else "
            + (f"to neutral at {c.neutral_rate:g} rad/s" if c.on_timeout == "neutral" else "hold"))

    def _send(self, value: float) -> None:
        msg = self._type()
        if self._multi:
            msg.data = [float(value)]
        else:
            msg.data = float(value)
        self._pub.publish(msg)

    def _on_steering(self, msg) -> None:
        self._take(self.bridge.command, msg)

    def _on_fallback(self, msg) -> None:
        self._take(self.bridge.fallback_command, msg)

    def _take(self, command, msg) -> None:
        try:
            value = command(monotonic_ns(), float(msg.data))
        except Exception:  # noqa: BLE001 - never die on a bad message
            self.bad_messages += 1
            return
        if value is not None:
            self._send(value)

    # ------------------------------------------------------------------ status
    def _publish_diagnostics(self, now: int, final: bool | str = False) -> None:
        b, counters = self.bridge, self.bridge.counters
        since = {k: counters[k] - self._reported[k] for k in counters}
        listeners = self._pub.get_subscription_count()
        output = self.node.resolve_topic_name(topics.ACTUATOR_COMMAND)
        deaf = (f"nothing subscribes {output}: is the actuator's driver running, and the topic remapped onto "
                "its?") if not listeners and not final else ""
        silent = ("no kite/steering yet" if b.last_ns is None else
                  f"no kite/steering for {b.age_ns(now) * 1e-9:.1f} s")
        fallback_age = b.fallback_age_ns(now)
        if b.state == "fallback":  # the kite's own controller flies it: the ground's is lost
            if b.primary_live(now):  # back, not handed the kite yet
                silent = f"kite/steering back, handed back once it has come for {self.config.handback_delay:g} s"
            level, message = dg.ERROR, (f"{silent}: flying the fallback controller's commands "
                                        f"(kite/steering_fallback; sent {b.last_output:.6g})")
        elif b.state == "timed_out":
            if self.config.on_timeout == "hold":  # a turn held for ever: what the bridge is there to prevent
                level, doing = dg.ERROR, "holding the last command sent (on_timeout hold)"
            elif not b.settled(now):  # the fail-safe is taking the kite's steering over
                level, doing = dg.ERROR, "ramping to neutral"
            else:  # at neutral: also what a deactivated controller leaves, so no ERROR
                level, doing = dg.WARN, "at neutral"
            if fallback_age is not None:
                silent += f" nor kite/steering_fallback for {fallback_age * 1e-9:.1f} s"
            message = f"{silent}: {doing} (sent {b.last_output:.6g})"
        elif deaf:  # before a flight too: the kite could not be steered (kite-operator check: a FAIL)
            level, message, deaf = dg.ERROR, deaf, ""
        elif b.state == "waiting":  # before a flight (the controller not active): as it should be
            level, message = dg.OK, "waiting for the first kite/steering command (nothing sent yet)"
        elif b.state == "resuming":
            level, message = dg.WARN, (f"ramping to the commands at {self.config.neutral_rate:g} rad/s from where "
                                       + {"timed_out": "the fail-safe left the actuator",
                                          "fallback": "the fallback controller left the actuator"}.get(
                                              b.resumed_from, "it is taken to be at the start, neutral"))
        else:
            level, message = dg.OK, "forwarding"
        if deaf and b.state in ("fallback", "timed_out"):
            # an ERROR whatever else: the kite could not be steered (a check after a hand-back too)
            level, message, deaf = dg.ERROR, f"{deaf}; {message}", ""
        notes = [deaf] if deaf else []
        if b.state in ("forwarding", "resuming") and fallback_age is not None:
            if b.fallback_live(now):
                message += "; the fallback controller standing by"
            else:  # heard once, now silent: a lost kite/steering would go to the fail-safe, not to it
                notes.append(f"the fallback controller silent for {fallback_age * 1e-9:.1f} s (kite/steering_fallback)")
        if since["refused_nonfinite"]:
            notes.append(f"{since['refused_nonfinite']} non-finite command(s) refused")
        if since["clipped"]:
            notes.append(f"{since['clipped']} command(s) clipped to ±{self.config.steering_limit:g} rad")
        if notes:
            if level == dg.OK:
                level = dg.WARN
            message = "; ".join([message, *notes])
        if final:  # (a WARN: nothing bridges the kite's steering any more)
            level, message = dg.WARN, (f"stopped after {counters['forwarded']} commands forwarded" +
                                       (f" and {counters['fallback_forwarded']} of the fallback's"
                                        if counters["fallback_forwarded"] else "") +
                                       ("; the actuator sent to neutral" if final == "neutral" else ""))
        age = b.age_ns(now)
        self.diag.publish(self.node.get_clock().now().nanoseconds, level, message, {
            **counters, "state": b.state, "bad_messages": self.bad_messages, "subscribers": listeners,
            "last_command_age_ms": "" if age is None else round(age * 1e-6, 1),
            "fallback_command_age_ms": "" if fallback_age is None else round(fallback_age * 1e-6, 1),
            "last_output": "" if b.last_output is None else b.last_output,
            # its settings, for kite-operator check (the example's scale and offset; its limit and
            # timeout against the controller's)
            "scale": self.config.scale, "offset": self.config.offset, "steering_limit": self.config.steering_limit,
            "command_timeout": self.config.command_timeout, "fallback_timeout": self.config.fallback_timeout,
            "handback_max_gap": self.config.handback_max_gap, "on_timeout": self.config.on_timeout})
        self._reported = dict(counters)
        self._last_report_ns, self._state_reported = now, b.state

    def poll(self) -> float | None:
        now = monotonic_ns()
        value = self.bridge.tick(now)
        if value is not None:
            self._send(value)
        if (self.bridge.state != self._state_reported or self._last_report_ns is None
                or now - self._last_report_ns >= REPORT_PERIOD_NS):  # (at once on a change of state)
            self._publish_diagnostics(now)
        return min(0.05, self.config.output_period_ns * 1e-9)

    def run(self, executor) -> int:
        spin(executor, lambda: bool(self.stop), self.poll)
        final: bool | str = True
        if self.bridge.state != "waiting" and self.bridge.sent_steering != 0.0:
            # stopped (SIGINT, SIGTERM) with the actuator off neutral: left so, the pod would
            # hold it; one neutral command on the way out, a step at the end of the bridge's life
            self._send(self.bridge.neutral(monotonic_ns()))
            wait_acknowledged(self._pub, 50_000_000, 500_000_000, lambda: False)
            final = "neutral"
        self._publish_diagnostics(monotonic_ns(), final=final)
        self.diag.flush(1.0)
        c = self.bridge.counters
        self.node.get_logger().info(f"stopped: {c['forwarded']} commands forwarded, {c['fallback_forwarded']} of the "
                                    f"fallback's ({c['fallback_takeovers']} takeovers), {c['timeouts']} timeouts, "
                                    f"{c['refused_nonfinite']} refused, {c['clipped']} clipped")
        return 0


def main(argv: list[str] | None = None) -> int:
    """Console script ``kite-actuator-bridge`` (``--ros-args -p bridge.scale:=0.5 ...``)."""
    return node_main("kite-actuator-bridge", __doc__, argv, ActuatorBridgeNode, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
