"""``kite-nav-adapter``: a kite's navigation sensors → the contract's five measurement topics,
so kite-controller flies on an INS/GNSS as it flies the simulated kite.

It reads what an INS driver publishes in ROS's conventions (relative names, remap them onto
the driver's):

* ``nav/odometry`` (nav_msgs/Odometry, REP 105): position and orientation in an ENU frame,
  velocity in the body frame (``adapter.twist_frame``);
* ``nav/imu`` (sensor_msgs/Imu, REP 145): specific force and body rates (its orientation is
  not read: the odometry's is used);
* ``nav/wind`` (geometry_msgs/Vector3Stamped): the wind at the kite in the ENU frame, or in
  frame ``ground`` (not read with ``adapter.wind_source: parameter``);

and publishes ``kite/position``, ``kite/velocity``, ``kite/acceleration``,
``kite/apparent_wind`` and ``kite/attitude`` (the contract's QoS), one stamp per set: the
odometry's. The map (ground frame downwind from ``adapter.wind_from``, lever arm, specific
force → kinematic acceleration, attitude of the thesis' body frame from the airflow and the
pod axis) is :mod:`kite_msgs_py.navigation`'s, tested without ROS; this node is glue.

The inputs are read best effort (a reliable driver matches too; ``ros.reliable_inputs`` reads
them reliable, as kite-fly's lockstep graph does), from when every output has
``ros.min_subscribers`` readers (default 0: at once). A message it cannot use is counted and
dropped, never fatal; nothing non-finite is published. Its status goes to ``/diagnostics``
as ``kitetrack/nav_adapter`` once a second of wall time and of the node's clock, and as it
exits (the whole run's counts, for the bag): sets published, odometry
dropped by reason (decimated, no_imu, no_wind, invalid with the last reason, out_of_order),
restarts after a clock step, single sets whose wind blew against ground x, where the measured
mean wind comes from and blows to (WARN when it blows more than
``adapter.wind_misalignment_warn`` off ground x), the age of the last set's stamp on this
node's clock; ERROR when no set came for a second (two sets' intervals at a low rate).
docs/controller_node.md, "Flying on an INS".
Parameters: ``adapter.<field>`` of :class:`~kite_msgs_py.navigation.NavAdapterConfig` and
``ros.<field>`` of :class:`NavAdapterNodeConfig`, read at start-up (a bad value ends the node with one line, exit status 2).
"""

from __future__ import annotations

import dataclasses
import sys

from kite_msgs_py import conversions as cv
from kite_msgs_py import diagnostics as dg
from kite_msgs_py import qos, topics
from kite_msgs_py.config import Config, param
from kite_msgs_py.navigation import DROP_REASONS, NavAdapterConfig, NavigationAdapter, describe_drops

from . import NODE_OPTIONS, Diagnostics, _import_type, declare_config, monotonic_ns, node_main, spin

__all__ = ["NODE_NAME", "NavAdapterNode", "main"]

NODE_NAME = "kite_nav_adapter"


@dataclasses.dataclass(frozen=True)
class NavAdapterNodeConfig(Config):
    """ROS-side settings of ``kite-nav-adapter`` (parameters ``ros.*``)."""

    section = "ros"
    min_subscribers: int = param(0, ge=0, le=100,
                                 doc="read the inputs only once each measurement topic has this many matched "
                                     "subscribers (kite-fly --ins: the controller and the recorder, so the first "
                                     "set reaches both); 0: at once")
    reliable_inputs: bool = param(False, doc="read the inputs reliable (a lockstep sim's sensors) instead of best "
                                             "effort (a driver's SensorDataQoS)")

REPORT_PERIOD_NS = 1_000_000_000  #: /diagnostics once per second of wall time and of the node's clock
#: a set stamped further than this from the node's clock is worth a WARN (the INS on another clock)
STAMP_OFFSET_WARN_NS = 1_000_000_000


def _rounded(value: float | None, turn: bool = False) -> float | str:
    """A direction for /diagnostics [deg], to 0.1 (``turn``: in [0, 360), so 359.98 is 0.0);
    empty when there is none."""
    if value is None:
        return ""
    value = round(value, 1)
    return (value % 360.0 if turn else value) + 0.0  # (+ 0.0: no "-0.0")


class NavAdapterNode:
    """The ``kite-nav-adapter`` node (see the module docstring)."""

    def __init__(self, stop, node=None) -> None:
        from rclpy.node import Node

        self.stop = stop
        self.node = n = node or Node(NODE_NAME, **NODE_OPTIONS)
        cfgs = declare_config(n, {"adapter": NavAdapterConfig, "ros": NavAdapterNodeConfig})
        self.config: NavAdapterConfig = cfgs["adapter"]
        self.ros: NavAdapterNodeConfig = cfgs["ros"]
        self.adapter = NavigationAdapter(self.config)
        self.bad_messages = 0  # messages that raised while read (never fatal)
        self.not_finite = 0  # sets not published for a non-finite value (the last guard)
        self.published = 0
        self._last_set_wall_ns: int | None = None
        self._last_set_stamp_ns: int | None = None
        self._last_set_offset_ns: int | None = None  # this node's clock less the last set's stamp, as it went out
        self._pubs = {t: n.create_publisher(_import_type(topics.message_type(t)), t, qos.qos_profile(t))
                      for t in topics.MEASUREMENT_TOPICS}
        a = self.adapter
        self._inputs = {topics.NAV_ODOMETRY: self._reader(lambda msg: a.add_odometry(cv.odometry_from_msg(msg))),
                        topics.NAV_IMU: self._reader(lambda msg: a.add_imu(cv.imu_from_msg(msg)))}
        if self.config.wind_source == "topic":
            self._inputs[topics.NAV_WIND] = self._reader(
                lambda msg: a.add_wind(cv.stamp_ns(msg), cv.vector_from_msg(msg), msg.header.frame_id))
        self._subs: list = []
        self._subscribe_when_matched()
        self.diag = Diagnostics(n, "nav_adapter")
        self._reported = dict(self.adapter.counters)
        self._last_report_ns: int | None = None
        self._last_report_clock_ns = 0
        c = self.config
        log = n.get_logger()
        log.info(f"kite-nav-adapter: ground x points to {(c.wind_from + 180.0) % 360.0:g} deg (downwind of a wind "
                 f"from {c.wind_from:g} deg), {'every set' if c.rate == 0 else f'about {c.rate:g} sets/s'}, wind "
                 f"from {'nav/wind' if c.wind_source == 'topic' else f'{c.wind_speed:g} m/s along x'}")
        if not c.nav_frame:
            log.warning("adapter.nav_frame is empty: every odometry frame is taken for east-north-up with true "
                        "north (an odom frame or a magnetic heading would turn the figure eight)")

    def _subscribe_when_matched(self) -> None:
        """The inputs' subscriptions, once every output has ``ros.min_subscribers`` readers."""
        if self._subs or any(p.get_subscription_count() < self.ros.min_subscribers for p in self._pubs.values()):
            return
        for t, cb in self._inputs.items():
            profile = qos.qos_profile(t, reliability="reliable" if self.ros.reliable_inputs else None)
            self._subs.append(self.node.create_subscription(_import_type(topics.message_type(t)), t, cb, profile))

    # ------------------------------------------------------------------ callbacks
    def _publish(self, sets) -> None:
        for m in sets:
            if not m.is_finite():  # measurement_from_navigation checks its inputs; this is the last guard
                self.not_finite += 1
                continue
            msgs = cv.measurement_to_msgs(m)
            for t in topics.MEASUREMENT_TOPICS:
                self._pubs[t].publish(msgs[t])
            self.published += 1
            self._last_set_wall_ns = monotonic_ns()
            self._last_set_stamp_ns = m.stamp_ns
            # how far the set's stamp lay from this node's clock as it went out: the drivers'
            # clock offset (and their latency), which a silence after it does not change
            self._last_set_offset_ns = self.node.get_clock().now().nanoseconds - m.stamp_ns

    def _reader(self, add):
        """A subscription callback: ``add(msg)`` feeds the adapter; its sets are published. A
        message that raises is counted, never fatal."""
        def read(msg) -> None:
            try:
                sets = add(msg)
            except Exception:  # noqa: BLE001 - never die on a bad message
                self.bad_messages += 1
                return
            self._publish(sets)

        return read

    # ------------------------------------------------------------------ status
    def _publish_diagnostics(self, final: bool = False) -> None:
        """Once a second of wall time, and of the node's clock (sim time in a simulated graph,
        which may run 50 times faster), and at the end: the level says what happened since the
        last report."""
        wall = monotonic_ns()
        now = self.node.get_clock().now().nanoseconds
        if not final and self._last_report_ns is not None and wall - self._last_report_ns < REPORT_PERIOD_NS \
                and 0 <= now - self._last_report_clock_ns < REPORT_PERIOD_NS:
            return
        self._last_report_ns, self._last_report_clock_ns = wall, now
        counters = self.adapter.counters
        since = {r: counters[r] - self._reported[r] for r in (*DROP_REASONS, "restarts")}
        drops = describe_drops(since)
        if drops and self.adapter.last_invalid and (since["invalid"] or since["no_wind"] or since["no_imu"]):
            drops += f"; last: {self.adapter.last_invalid}"
        notes = []
        if since["restarts"]:
            notes.append(f"{since['restarts']} restart(s): {self.adapter.last_restart}")
        # one set's wind against ground x is a deep lull in gusts (a --ins run at σ = 1.2 met one
        # 4 s in); a wind_from the wrong way round turns the mean, which wind_misalignment judges
        lag_ns = None if self._last_set_stamp_ns is None else now - self._last_set_stamp_ns
        # judged as the set went out: the INS merely stopping had been blamed on its clock (a walkthrough)
        offset_ns = self._last_set_offset_ns
        if offset_ns is not None and abs(offset_ns) > STAMP_OFFSET_WARN_NS and not final:
            notes.append(f"the last set's stamp was {offset_ns * 1e-9:+.3g} s from this node's clock as it went out "
                         f"(the controller's stamp_check drops parts older than its measurement_timeout: is the INS on "
                         f"this clock?)")
        if misaligned := self.adapter.wind_misalignment():
            notes.append(misaligned)
        waiting = self.adapter.waiting_long  # (not those a window makes wait for the rates after them)
        if waiting:
            notes.append(f"{waiting} odometry message(s) waiting longer than the pairing needs for their IMU sample "
                         "or wind")
        # silence is an error only after two sets' worth of it (at a low rate, a second is not)
        quiet_ns = max(REPORT_PERIOD_NS, 2 * self.config.period_ns)
        silent_ns = None if self._last_set_wall_ns is None else wall - self._last_set_wall_ns
        if final:  # the run's (or the driver's) end is no silence to report
            level = dg.WARN if drops else dg.OK
            message = f"stopped after {counters['sets']} sets" + (f" ({drops} in the last period)" if drops else "")
        elif counters["odometry"] == 0:
            level, message = dg.STALE, "no odometry received yet"
        elif silent_ns is None or silent_ns > quiet_ns:
            level = dg.ERROR
            message = ("no measurement set yet" if silent_ns is None else
                       f"no measurement set for {silent_ns * 1e-9:.1f} s") + (f" (dropped: {drops})" if drops else "")
        elif drops or notes:
            level, message = dg.WARN, f"dropped odometry: {drops}" if drops else ""
        else:
            level, message = dg.OK, "publishing"
        if notes and not final:
            message = "; ".join([message, *notes]) if message else "; ".join(notes)
        lag = "" if lag_ns is None else round(lag_ns * 1e-6, 1)
        self.diag.publish(now, level, message, {
            **counters, "pending": self.adapter.pending, "published": self.published, "last_invalid": self.adapter.last_invalid,
            "last_restart": self.adapter.last_restart, "bad_messages": self.bad_messages,
            "not_finite": self.not_finite, "last_set_age_ms": lag,
            "ground_x_heading_deg": (self.config.wind_from + 180.0) % 360.0,
            "wind_from_measured_deg": _rounded(self.adapter.wind_from_measured_deg, turn=True),
            "wind_azimuth_deg": _rounded(self.adapter.wind_azimuth_deg)})
        self._reported = dict(counters)

    def poll(self) -> float | None:
        self._subscribe_when_matched()
        self._publish_diagnostics()
        return 0.05

    def run(self, executor) -> int:
        spin(executor, lambda: bool(self.stop), self.poll)
        self._publish_diagnostics(final=True)  # the counts of the whole run, for the bag
        self.diag.flush(1.0)
        c = self.adapter.counters
        self.node.get_logger().info(
            f"stopped: {c['sets']} sets from {c['odometry']} odometry messages "
            f"({', '.join(f'{r} {c[r]}' for r in DROP_REASONS)})")
        return 0


def main(argv: list[str] | None = None) -> int:
    """Console script ``kite-nav-adapter`` (``--ros-args -p adapter.wind_from:=250.0 ...``)."""
    return node_main("kite-nav-adapter", __doc__, argv, NavAdapterNode, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
