"""``kite-sensors``: the sensor and turbulence node of the simulated graph.

It owns the two random processes of a run, seeded from the shared parameters exactly as
the in-process runner seeds them, so the ROS graph flies in bit-identical wind and sees
bit-identical noise:

* the turbulence model (:func:`kite_sim.turbulence.make_wind`): the gust grid values the
  plant integrates over are sent to ``kite-plant`` on ``sim/ack`` (float64 survives CDR
  exactly); for the full Dryden model, whose grid depends on the kite's altitude and
  airspeed, each segment is computed on the plant's ``wind_request`` with its hints;
* the sensor suite (:class:`kite_sim.sensors.SensorSuite`): at every sample instant of
  ``sim/state`` it measures the plant's truth readout (noise, dropout), publishes the
  contract's ``wind`` (wind at the kite at the sample time) and releases every set whose
  release time (stamp + ``sensors.latency`` + its jitter) is due at that instant on the five measurement topics (one
  stamp = the sample time). Then it acks the instant on ``sim/ack`` with the stamps it
  released, so the plant knows how many answers to wait for.

It keeps no clock of its own: its time is the instant of each ``sim/state``. Parameters:
``sensors.*``, ``wind.*``, ``turbulence.*`` (seeds included) and ``ros.*`` of
:class:`SensorsNodeConfig`.
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np

from kite_msgs_py import conversions as cv
from kite_msgs_py import diagnostics as dg
from kite_msgs_py import qos, topics
from kite_msgs_py.config import Config, param
from kite_msgs_py.navigation import NavAdapterConfig, navigation_from_measurement
from kite_sim.sample import PlantSample
from kite_sim.sensors import SensorConfig, SensorSuite
from kite_sim.turbulence import TurbulenceConfig, TurbulentWind, grid_span, make_wind
from kite_sim.wind import WindConfig

from . import (
    NODE_OPTIONS,
    Diagnostics,
    _import_type,
    cdr_joint_state,
    declare_config,
    monotonic_ns,
    names_block,
    node_main,
    read_joint_state,
    spin,
)

__all__ = ["NODE_NAME", "SensorsNodeConfig", "SensorsNode", "main"]

NODE_NAME = "kite_sensors"
_STATE_NAMES = names_block(topics.SIM_STATE_NAMES)
_I = {n: i for i, n in enumerate(topics.SIM_STATE_NAMES)}
_R = _I["time"]
#: gust grid points sent beyond the next sample time (float rounding margin of grid_span)
_GUST_MARGIN = 2


@dataclasses.dataclass(frozen=True)
class SensorsNodeConfig(Config):
    """ROS-side settings of ``kite-sensors`` (parameters ``ros.*``)."""

    section = "ros"
    min_subscribers: int = param(1, ge=0, le=100,
                                 doc="each measurement topic needs this many matched subscribers before the "
                                     "sensors report ready (controller, recorder)")
    hello_period: float = param(0.1, gt=0.0, le=10.0, unit="s", doc="how often to announce readiness (wall)")
    output: str = param("contract", choices=("contract", "ins"),
                        doc="contract: the five measurement topics; ins: what an INS in the kite reports "
                            "(nav/odometry, nav/imu, nav/wind; adapter.* gives its frame), for kite-nav-adapter "
                            "to turn back into them (kite-fly --ins)")


class SensorsNode:
    """The ``kite-sensors`` node (see the module docstring)."""

    def __init__(self, stop, node=None) -> None:
        from rclpy.node import Node
        from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
        from sensor_msgs.msg import JointState

        self.stop = stop
        self.node = node or Node(NODE_NAME, **NODE_OPTIONS)
        cfgs = declare_config(self.node, {"sensors": SensorConfig, "wind": WindConfig,
                                          "turbulence": TurbulenceConfig, "ros": SensorsNodeConfig,
                                          "adapter": NavAdapterConfig})
        self.ros: SensorsNodeConfig = cfgs["ros"]
        self.turbulence: TurbulenceConfig = cfgs["turbulence"]
        self.suite = SensorSuite(cfgs["sensors"])
        wind = make_wind(cfgs["wind"], self.turbulence)
        self.wind = wind if isinstance(wind, TurbulentWind) else None
        self.hinted = self.turbulence.model == "dryden"
        self._gust_next = 0  # first grid index not yet sent to the plant

        n = self.node
        types = {topics.POSITION: PointStamped, topics.VELOCITY: Vector3Stamped,
                 topics.ACCELERATION: Vector3Stamped, topics.APPARENT_WIND: Vector3Stamped,
                 topics.ATTITUDE: QuaternionStamped}
        self.ins: NavAdapterConfig | None = cfgs["adapter"] if self.ros.output == "ins" else None
        if self.ins is None:
            self._pubs = {t: n.create_publisher(types[t], t, qos.qos_profile(t)) for t in topics.MEASUREMENT_TOPICS}
        else:  # reliable, as the lockstep needs (kite-nav-adapter reads them reliable in kite-fly's graph)
            self._pubs = {t: n.create_publisher(_import_type(topics.message_type(t)), t,
                                                qos.qos_profile(t, reliability="reliable"))
                          for t in (topics.NAV_WIND, topics.NAV_IMU, topics.NAV_ODOMETRY)}
        self._pub_wind = n.create_publisher(Vector3Stamped, topics.WIND, qos.qos_profile(topics.WIND))
        self._pub_ack = n.create_publisher(JointState, topics.SIM_ACK, qos.qos_profile(topics.SIM_ACK))
        self._sub_state = n.create_subscription(JointState, topics.SIM_STATE, self._on_state,
                                                qos.qos_profile(topics.SIM_STATE), raw=True)
        self.diag = Diagnostics(n, "sensors")
        self.started = False
        self.finished = False
        self.now_ns = 0
        self._last_hello = 0
        self.counters = {"instants": 0, "wind_requests": 0, "bad_messages": 0, "callback_errors": 0, "not_finite": 0}
        self._level, self._message = dg.STALE, "waiting for kite-plant"
        n.get_logger().info(f"kite-sensors ready: {self.suite.config.rate:g} Hz, latency {self.suite.config.latency:g} s "
                            f"+ U[0, {self.suite.config.latency_jitter:g}] s, "
                            f"turbulence {self.turbulence.model}")

    # ------------------------------------------------------------------ gusts
    def _gust_upto(self, t_ns: int, horizon_ns: int) -> tuple[int, np.ndarray]:
        """Grid values not sent yet, up to the grid point covering ``horizon_ns``."""
        if self.wind is None or self.hinted:
            return -1, np.empty((0, 3))
        step = self.turbulence.grid_step
        _, j1 = grid_span(t_ns * 1e-9, horizon_ns * 1e-9, step)
        j1 += _GUST_MARGIN
        first = self._gust_next
        if j1 < first:
            return -1, np.empty((0, 3))
        values = self.wind.generator.values(first, j1)
        self.wind.generator.discard_before(first)
        self._gust_next = j1 + 1
        return first, values

    def _ack(self, stamp: int, *, hello=False, released=(), gust=(-1, np.empty((0, 3))), segment=None) -> None:
        nr = self.suite.next_release_ns
        pos = [1.0 if hello else 0.0, float(nr) if nr is not None else -1.0, float(self.suite.next_sample_ns),
               float(gust[0]), 0.0, 0.0, 0.0]
        effort = gust[1]
        if segment is not None:
            pos[4:7] = [1.0, float(segment.params[5]), float(segment.params[6])]
            effort = segment.gust
        self._pub_ack.publish(cdr_joint_state(stamp, topics.SIM_ACK_NAMES, pos, released, effort))

    # ------------------------------------------------------------------ callbacks
    def _on_state(self, data: bytes) -> None:
        try:
            self._handle_state(data)
        except Exception as exc:  # noqa: BLE001 - never die on a bad message
            self.counters["callback_errors"] += 1
            self.node.get_logger().error(f"sim/state: {exc!r}", throttle_duration_sec=1.0)

    def _handle_state(self, data: bytes) -> None:
        try:
            stamp, names, v, _, _ = read_joint_state(data, _STATE_NAMES)
            if names != topics.SIM_STATE_NAMES:
                raise ValueError("unexpected names")
        except ValueError as exc:
            self.counters["bad_messages"] += 1
            self.node.get_logger().warning(f"bad sim/state: {exc}", throttle_duration_sec=1.0)
            return
        self.started = True
        self.now_ns = stamp
        if v[_I["final"]] == 1.0:
            self.finished = True
            self._level, self._message = dg.OK, f"run over at t = {stamp * 1e-9:.3f} s"
            self._publish_diagnostics()
            return
        if v[_I["wind_request"]] == 1.0:
            self._wind_request(stamp, v)
            return
        self.counters["instants"] += 1
        sample = None
        if v[_I["sampled"]] == 1.0:
            sample = self._sample(v)
            self.suite.take(sample, stamp_ns=stamp)
        released = self.suite.release(stamp)
        wall = monotonic_ns()
        pairs = []
        for m in released:  # the controller's input first: it is the critical path
            if not m.is_finite():  # a state gone non-finite: nothing with NaN goes out (the plant ends such a run)
                self.counters["not_finite"] += 1
                self.node.get_logger().error(f"measurement set {m.stamp_ns} ns not finite: not published",
                                             throttle_duration_sec=1.0)
                continue
            if self.ins is None:
                for topic, payload in cv.cdr_measurement(m).items():
                    self._pubs[topic].publish(payload)
            else:
                self._publish_ins(m)
            pairs += [float(m.stamp_ns), float(wall)]
        if sample is not None and np.all(np.isfinite(sample.wind)):  # before the ack: the plant waits for it
            self._pub_wind.publish(cv.cdr_vector3_stamped(stamp, sample.wind))
        self._ack(stamp, released=pairs, gust=self._gust_upto(stamp, self.suite.next_sample_ns))
        if self.diag.due(stamp, self._level):
            self._level, self._message = dg.OK, "sampling"
            self._publish_diagnostics()

    def _publish_ins(self, m) -> None:
        """The set as an INS at the kite's point would report it (ENU frame ``map``, body frame
        ``ins`` = the contract's body frame), the wind first and the odometry last: the
        adapter makes the set when the odometry arrives."""
        odometry, imu, wind = navigation_from_measurement(m, self.ins)
        self._pubs[topics.NAV_WIND].publish(cv.vector3_stamped(m.stamp_ns, wind, odometry.frame_id))
        self._pubs[topics.NAV_IMU].publish(cv.imu_to_msg(imu))
        self._pubs[topics.NAV_ODOMETRY].publish(cv.odometry_to_msg(odometry))

    def _wind_request(self, stamp: int, v: np.ndarray) -> None:
        self.counters["wind_requests"] += 1
        t0, t1 = float(v[_I["segment_t0"]]), float(v[_I["segment_t1"]])
        hint = v[_I["hint_x"]: _I["hint_z"] + 1]
        airspeed = float(v[_I["hint_airspeed"]])
        if self.wind is None:
            self._ack(stamp)
            return
        if self.hinted:
            position = None if np.isnan(hint).all() else np.array(hint, dtype=float)
            seg = self.wind.segment(t0, t1, position, None if math.isnan(airspeed) else airspeed)
            self._ack(stamp, segment=seg)
            return
        # index-only grid: the plant holds what was sent; send on up to the segment's end
        self._ack(stamp, gust=self._gust_upto(stamp, int(math.ceil(t1 * 1e9))))

    @staticmethod
    def _sample(v: np.ndarray) -> PlantSample:
        r = v[_R:]
        return PlantSample(
            time=float(r[0]), position=r[1:4].copy(), velocity=r[4:7].copy(), acceleration=r[7:10].copy(),
            wind=r[10:13].copy(), apparent_wind=r[13:16].copy(), pod_vector=r[16:19].copy(),
            attitude=r[19:23].copy(), angle_of_attack=float(r[23]), tether_length=float(r[24]),
            ground_force=r[25:28].copy(), node_count=int(r[28]),
        )

    # ------------------------------------------------------------------ readiness, diagnostics
    def _ready(self) -> bool:
        if self._pub_ack.get_subscription_count() < 1:
            return False
        return all(p.get_subscription_count() >= self.ros.min_subscribers for p in self._pubs.values())

    def _publish_diagnostics(self) -> None:
        s = self.suite
        self.diag.publish(self.now_ns, self._level, self._message, {
            "sim_time_s": self.now_ns * 1e-9,
            "samples_taken": s.taken,
            "samples_dropped": s.dropped,
            "sets_released": s.released,
            "sets_pending": s.pending,
            **self.counters,
        })

    def poll(self) -> float | None:
        if self.started:
            return None
        now = monotonic_ns()
        if now - self._last_hello >= self.ros.hello_period * 1e9:
            self._last_hello = now
            if self._ready():
                self._ack(0, hello=True, gust=self._resend_initial_gust())
            if self.diag.due_wall(self._level):  # sim time stands at 0 until the run starts
                self._publish_diagnostics()
        return self.ros.hello_period / 2

    def _resend_initial_gust(self):
        self._gust_next = 0
        return self._gust_upto(0, self.suite.next_sample_ns)

    def run(self, executor) -> int:
        spin(executor, lambda: bool(self.stop), self.poll)
        return 0


def main(argv: list[str] | None = None) -> int:
    """Console script ``kite-sensors`` (``--ros-args --params-file run.yaml``)."""
    return node_main("kite-sensors", __doc__, argv, SensorsNode, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
