"""``kite-plant``: the kite-and-tether plant as a ROS 2 node, the clock of the simulated graph.

It integrates :class:`kite_sim.plant.KitePlant` (the same object the in-process runner
flies) over exactly the intervals :class:`kite_sim.runner.ClosedLoop` integrates, so the
ROS graph and ``--transport inprocess`` give the same numbers for the same seed. Per event
instant t (integer ns; the event rule of :class:`kite_sim.runner.LockstepSchedule`):

1. set the winch's reel speed for t (:class:`kite_sim.runner.Winch` of the operator's
   ``winch/reel_speed``; a tension winch sets it after the sample, from its ground force);
   apply the commands due at t;
2. publish ``sim/state`` (the instant, with the truth readout at samples); ``/clock`` = t
   was published at the end of the previous instant (at t = 0 and in real time: here, first);
3. wait for ``kite-sensors``' ``sim/ack`` of t: which measurement sets it released at t
   (and the gust grid the plant flies in); at a sample time then publish ``sim/truth``;
4. wait for the controller's answer to each released set: one ``kite/controller/reference``
   stamped with the set's stamp and one ``kite/steering`` (with ``ros.actuator`` one
   ``actuator/command`` of kite-actuator-bridge, the kite's computer in the loop; in
   ``simulation.link_outage`` only that, with a fallback on board); the command is applied
   ``simulation.actuation_latency`` after t. After ``ros.answer_timeout`` (wall) without
   an answer it reports WARN on ``/diagnostics`` and goes on with the held command;
5. apply the commands due at t, publish ``/clock`` = the next instant (the earliest of:
   end, next sample, next release, next command, the winch's start, next whole second —
   the in-process runner's progress chunks) and step to it.

With ``ros.realtime`` the instants are paced to the wall clock (sim time advances with wall
time, HIL rehearsal) and answers are waited for at most half a sample period.

Parameters: the sections ``simulation``, ``plant``, ``wind``, ``turbulence``, ``sensors``
of :class:`kite_sim.runner.SimulationConfig` as ``section.field`` (e.g.
``plant.kite.mass``; ``kite-fly`` writes them with ``--params-file``), and ``ros.*`` of
:class:`PlantNodeConfig`. See ``docs/ros.md``.
"""

from __future__ import annotations

import array
import collections
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from kite_msgs_py import conversions as cv
from kite_msgs_py import diagnostics as dg
from kite_msgs_py import qos, topics
from kite_msgs_py.actuator import ActuatorBridgeConfig
from kite_msgs_py.cdr import float64_from_cdr, float64_multi_array_from_cdr, stamp_from_cdr
from kite_msgs_py.config import Config, param
from kite_msgs_py.measurement import ns_from_seconds
from kite_msgs_py.watchdog import LockstepWatchdog
from kite_controller.reference import REFERENCE_LENGTH
from kite_sim.config import PlantConfig
from kite_sim.plant import control_error
from kite_sim.runner import CycleCounter, RunSettings, Winch, next_instant_ns, sim_truth_values
from kite_sim.sensors import SensorConfig, SensorSuite
from kite_sim.turbulence import TurbulenceConfig, grid_span, make_wind
from kite_sim.wind import WindConfig, WindSegment

from . import (
    NODE_OPTIONS,
    WAITING_FOR_OPERATOR,
    Diagnostics,
    declare_config,
    monotonic_ns,
    names_block,
    node_main,
    read_joint_state,
    spin,
    wait_acknowledged,
)

__all__ = ["NODE_NAME", "PlantNodeConfig", "RemoteWind", "NeedSegment", "PlantNode", "main"]

NODE_NAME = "kite_plant"
_ACK_NAMES = names_block(topics.SIM_ACK_NAMES)
_TRACKING_NAMES = names_block(topics.TRACKING_NAMES)
#: ros.realtime: an instant begun this much after its wall time counts as late (a 10 Hz
#: sample period: beyond the poll's granularity, and what a controller on the wall clock sees)
REALTIME_LATE_NS = 100_000_000
#: at a release instant, wait at most this long [ns of wall time] for /clock's acknowledgement
#: (with ros.realtime _CLOCK_ACK_WAIT_REALTIME_NS: the wall clock does not wait), and after a
#: wait that ran out, release without waiting for _CLOCK_ACK_PAUSE_NS. 1 s, not the 0.25 s of
#: the twenty-first session: a reader's process preempted for 0.25 s on a loaded box (the
#: test suite's other worker) then paused the waits for 5 s of a short run
_CLOCK_ACK_WAIT_NS = 1_000_000_000
_CLOCK_ACK_WAIT_REALTIME_NS = 250_000_000
_CLOCK_ACK_PAUSE_NS = 5_000_000_000
#: sim time: every this many samples, wait until every reliable reader of sim/truth (the
#: recorder) has acknowledged all of it before the next (a quarter of the writers' history,
#: qos.RELIABLE_DATA's 1000: a recorder stopped or descheduled loses nothing), in waits of
#: _TRUTH_ACK_CHUNK_NS (a signal is handled between them), at most _TRUTH_ACK_MAX_NS, after
#: which the run does not wait for it again (a reader that took nothing for that long is
#: broken or gone: a Fast DDS shared-memory port of a process resumed after SIGSTOP can stay
#: dead, and waiting again every 250 samples had nearly stopped such a run)
_TRUTH_ACK_EVERY = 250
_TRUTH_ACK_CHUNK_NS = 1_000_000_000
_TRUTH_ACK_MAX_NS = 10_000_000_000
_ACK = {n: i for i, n in enumerate(topics.SIM_ACK_NAMES)}


def _remember(history: dict, key, value, limit: int) -> None:
    """``history[key] = value``, forgetting the oldest entry (insertion order) beyond ``limit``."""
    history[key] = value
    if len(history) > limit:
        history.pop(next(iter(history)))


@dataclasses.dataclass(frozen=True)
class PlantNodeConfig(Config):
    """ROS-side settings of ``kite-plant`` (parameters ``ros.*``)."""

    section = "ros"
    answer_timeout: float = param(2.0, gt=0.0, le=3600.0, unit="s",
                                  doc="wall time to wait for the controller's answers before a WARN and going on")
    sensors_timeout: float = param(10.0, gt=0.0, le=3600.0, unit="s",
                                   doc="wall time to wait for kite-sensors' ack before stopping the run (ERROR)")
    expect_answers: bool = param(True, doc="wait for one steering + reference per released set (false: open loop)")
    wait_for_operator: bool = param(False, doc="start only after kite/power_setting and winch/reel_speed arrived")
    realtime: bool = param(False, doc="pace sim time to the wall clock (HIL rehearsal)")
    start_timeout: float = param(60.0, gt=0.0, unit="s", doc="give up when the graph is not ready after this long")
    stats_file: str = param("", doc="write the run's statistics (JSON) to this file at the end")
    exit_when_done: bool = param(True, doc="exit after the final instant (else keep spinning until SIGINT)")
    publish_tether: bool = param(False, doc="publish the tether's shape on sim/tether at every sample (a view of "
                                             "the sim; ~0.1 ms per sample on the lockstep's path)")
    watchdog_timeout: float = param(0.0, ge=0.0, le=3600.0, unit="s",
                                    doc="the controller's measurement_timeout: wait for its watchdog's commands at the "
                                        "instants kite_msgs_py.watchdog predicts (0: expect none; kite-fly sets it)")
    watchdog_period: float = param(0.05, gt=0.0, le=3600.0, unit="s",
                                   doc="the controller's watchdog period, min(0.5/rate, measurement_timeout/4) "
                                       "(kite-fly sets it)")
    watchdog_limit: float = param(0.0, ge=0.0, le=3600.0, unit="s",
                                  doc="the controller's stale_command_limit: no watchdog command once the data have "
                                      "been stale for longer than watchdog_timeout plus it (0: no limit; kite-fly "
                                      "sets it)")
    clock_subscribers: int = param(0, ge=0, le=100,
                                   doc="start only once /clock has this many matched subscribers (kite-fly: the "
                                       "recorder's, and the controller's two: rclpy's and the watchdog's), so none "
                                       "misses the first instant")
    truth_subscribers: int = param(0, ge=0, le=100,
                                   doc="start only once sim/truth has this many matched subscribers (kite-fly: 1, "
                                       "the recorder), so no truth sample goes out before the recorder can take it")
    actuator: bool = param(False, doc="fly kite-actuator-bridge's output (actuator/command, of the message and map of "
                                      "the section bridge) instead of kite/steering: the kite's computer in the "
                                      "loop (kite-fly --fallback, --link-outage with --realtime)")


class NeedSegment(Exception):
    """Raised by :class:`RemoteWind` when it does not hold the gusts a segment needs yet."""

    def __init__(self, t0: float, t1: float, position, airspeed) -> None:
        super().__init__(f"wind segment [{t0}, {t1}] not received yet")
        self.t0, self.t1 = float(t0), float(t1)
        self.position = np.array(position if position is not None else (math.nan,) * 3, dtype=float)
        self.airspeed = float(airspeed) if airspeed is not None else math.nan


class RemoteWind:
    """A :class:`kite_sim.wind.WindModel` whose gusts come from ``kite-sensors``.

    For models whose gust values depend only on the grid index (``none``,
    ``simplified_dryden``) it holds the grid values the sensors sent ahead and builds
    exactly the segment :class:`kite_sim.turbulence.TurbulentWind` would. For the full
    Dryden model, whose grid points depend on the kite's altitude and airspeed at the
    start of each segment, every segment is asked for (``wind_request``) with the plant's
    hints and served by the sensors' own ``TurbulentWind``. When a segment is not there,
    :meth:`segment` raises :class:`NeedSegment` before the plant has changed anything,
    so the caller can fetch it and retry the very same call.
    """

    def __init__(self, wind: WindConfig, turbulence: TurbulenceConfig) -> None:
        self.config = wind
        self.step = turbulence.grid_step
        self.hinted = turbulence.model == "dryden"
        self._first = 0
        self._values = np.empty((0, 3))
        self._prepared: tuple[tuple, WindSegment] | None = None

    def add_grid(self, first: int, values: np.ndarray) -> None:
        """Gust values [m/s] at grid indices first, first + 1, ... (duplicates ignored)."""
        values = np.asarray(values, dtype=float).reshape(-1, 3)
        if not len(values):
            return
        end = self._first + len(self._values)
        if not len(self._values):
            self._first, self._values = first, values.copy()
            return
        if first > end:
            raise ValueError(f"gust grid gap: have up to index {end - 1}, got {first}")
        new = values[end - first:] if first + len(values) > end else values[:0]
        if len(new):
            self._values = np.concatenate((self._values, new))

    def prepare(self, t0: float, t1: float, position, airspeed, seg: WindSegment) -> None:
        """The exact segment for the call segment(t0, t1, position, airspeed)."""
        self._prepared = (self._key(t0, t1, position, airspeed), seg)

    @staticmethod
    def _key(t0, t1, position, airspeed) -> tuple:
        pos = tuple(float(x) for x in position) if position is not None else None
        return float(t0), float(t1), pos, None if airspeed is None else float(airspeed)

    def segment(self, t0, t1, kite_position=None, airspeed=None) -> WindSegment:
        if self.hinted:
            key = self._key(t0, t1, kite_position, airspeed)
            if self._prepared is not None and self._prepared[0] == key:
                seg = self._prepared[1]
                self._prepared = None
                return seg
            raise NeedSegment(t0, t1, kite_position, airspeed)
        j0, j1 = grid_span(t0, t1, self.step)
        lo, hi = j0 - self._first, j1 - self._first
        if lo < 0 or hi >= len(self._values):
            raise NeedSegment(t0, t1, kite_position, airspeed)
        seg = WindSegment.make(self.config, j0 * self.step, self.step, self._values[lo: hi + 1])
        if lo > 0:  # the plant asks in time order: older grid values are never needed again
            self._values = self._values[lo:]
            self._first = j0
        return seg


class PlantNode:
    """The ``kite-plant`` node (see the module docstring)."""

    def __init__(self, stop, node=None) -> None:
        from rclpy.node import Node
        from geometry_msgs.msg import PointStamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64

        self.stop = stop
        self.node = node or Node(NODE_NAME, **NODE_OPTIONS)
        cfgs = declare_config(self.node, {
            "simulation": RunSettings, "plant": PlantConfig, "wind": WindConfig,
            "turbulence": TurbulenceConfig, "sensors": SensorConfig, "ros": PlantNodeConfig,
            "bridge": ActuatorBridgeConfig,  # (read with ros.actuator only)
        })
        self.settings: RunSettings = cfgs["simulation"]
        self.plant_config: PlantConfig = cfgs["plant"]
        self.wind_config: WindConfig = cfgs["wind"]
        self.turbulence: TurbulenceConfig = cfgs["turbulence"]
        self.ros: PlantNodeConfig = cfgs["ros"]
        #: with ros.actuator, the bridge's map, inverted for the steering its commands stand for
        self.actuator_map: ActuatorBridgeConfig | None = cfgs["bridge"] if self.ros.actuator else None
        #: with ros.actuator, simulation.link_outage: the sets released in it reach no ground
        #: controller, so none is answered (kite-clock-bridge, the link, drops them and the
        #: answers); without the kite's computer in the loop nothing cuts a link: none
        self.outage_ns = self.settings.link_outage_ns if self.actuator_map is not None else None
        #: a fallback controller answers the sets on the kite (simulation.fallback): in an outage
        #: its commands through the bridge are waited for; the fail-safe alone sends on its own
        #: clock, not per set (waiting for it would cost every instant of the outage its wait)
        self._fallback_on_board = self.actuator_map is not None and self.settings.fallback != "none"
        self.grid = SensorSuite(cfgs["sensors"])  # only its sample grid is used
        self.winch = Winch(self.settings, self.grid, self.plant_config.kite.power_setting)
        self._depower_warned = False
        self._grid_index = 0
        self.end_ns = ns_from_seconds(self.settings.duration)
        self.actuation_ns = ns_from_seconds(self.settings.actuation_latency)
        # the controller's watchdog commands in sim time come at instants this predicts
        self._watchdog = (LockstepWatchdog(ns_from_seconds(self.ros.watchdog_timeout),
                                           ns_from_seconds(self.ros.watchdog_period),
                                           ns_from_seconds(self.ros.watchdog_limit))
                          if self.ros.watchdog_timeout > 0.0 and self.ros.expect_answers else None)
        self.remote = None if self.turbulence.is_calm else RemoteWind(self.wind_config, self.turbulence)
        self.plant = None

        n = self.node
        self._pub_clock = n.create_publisher(Clock, topics.CLOCK, qos.qos_profile(topics.CLOCK))
        self._pub_state = n.create_publisher(JointState, topics.SIM_STATE, qos.qos_profile(topics.SIM_STATE))
        self._pub_truth = n.create_publisher(JointState, topics.SIM_TRUTH, qos.qos_profile(topics.SIM_TRUTH))
        self._pub_tether = None
        if self.ros.publish_tether:
            from nav_msgs.msg import Path

            self._pub_tether = n.create_publisher(Path, topics.SIM_TETHER, qos.qos_profile(topics.SIM_TETHER))
        self._tether: bytes | None = None  # the shape at this instant's sample, sent with sim/truth
        self._sub_ack = n.create_subscription(JointState, topics.SIM_ACK, self._on_ack,
                                              qos.qos_profile(topics.SIM_ACK), raw=True)
        if self.actuator_map is None:
            self._sub_steering = n.create_subscription(Float64, topics.STEERING, self._on_steering,
                                                       qos.qos_profile(topics.STEERING), raw=True)
        else:  # the actuator's driver: what kite-actuator-bridge sends, as the pod's driver reads it
            from std_msgs.msg import Float64MultiArray

            multi = self.actuator_map.message == "multi_array"
            self._sub_steering = n.create_subscription(Float64MultiArray if multi else Float64,
                                                       topics.ACTUATOR_COMMAND, self._on_steering,
                                                       qos.qos_profile(topics.ACTUATOR_COMMAND), raw=True)
        self._sub_reference = n.create_subscription(PointStamped, topics.REFERENCE, self._on_reference,
                                                    qos.qos_profile(topics.REFERENCE), raw=True)
        self._sub_power = n.create_subscription(Float64, topics.POWER_SETTING, self._on_power,
                                                qos.qos_profile(topics.POWER_SETTING), raw=True)
        self._sub_reel = n.create_subscription(Float64, topics.REEL_SPEED, self._on_reel,
                                               qos.qos_profile(topics.REEL_SPEED), raw=True)
        # simulation.cycles: the run ends as ClosedLoop's does, after the figure eights past
        # settling, counted from the controller's s_c (its tracking telemetry, waited for)
        # (open loop: no controller, no s_c; ClosedLoop then runs the whole duration too)
        self._cycles = self.settings.cycles if self.ros.expect_answers else 0.0
        self._s_c: dict[int, float] = {}  # stamp -> s_c of answered sets of this instant
        self._cycle_counter = CycleCounter(self._cycles, REFERENCE_LENGTH)
        # the telemetry also says when each set was answered (set_age): in the lockstep that
        # must be its release instant, which only this node knows (_check_set_age)
        self._sub_tracking = (n.create_subscription(JointState, topics.TRACKING, self._on_tracking,
                                                    qos.qos_profile(topics.TRACKING), raw=True)
                              if self.ros.expect_answers else None)
        self._release_ns: dict[int, int] = {}  # stamp -> release instant [ns] of the newest sets released
        self._clock_ack_pause_until_ns = 0  # monotonic [ns]: no acknowledgement waits before it
        self._truth_waits_given_up = False  # a sim/truth wait ran out: no more in this run
        self.diag = Diagnostics(n, "plant")

        # run state
        self.phase = "starting"  # starting | ack | answers | wind | paused | done
        self.now_ns = 0
        self._wall_start_ns: int | None = None
        self._created_ns = monotonic_ns()
        self._deadline_ns: int | None = None
        self._sensors_ready = False
        self._operator = {"power_setting": None, "reel_speed": None}
        self._commands: collections.deque[list] = collections.deque()  # [due_ns, value or None]
        self._awaiting: dict[int, int] = {}  # stamp -> publish wall time [ns] of sets not yet answered
        self._early: dict[int, int] = {}  # stamp -> receive wall time [ns] of answers that came before the ack
        # stamps given up on -> their release's wall time [ns], None once a late answer came
        # (insertion-ordered, the newest 10000)
        self._timed_out: dict[int, int | None] = {}
        self._released_now: list[int] = []
        #: actuator outputs waited for at this instant for the sets released in a link outage
        #: (the fallback's commands through the bridge; none come before its takeover)
        self._outage_outputs = 0
        self._steering_fifo: collections.deque[float] = collections.deque()
        self._next_release_ns: int | None = None
        self._pending_step: tuple[int, str] | None = None  # (target_ns, "step" | "construct")
        self._wind_need: NeedSegment | None = None
        self._clock_ns: int | None = None  # the last /clock published
        self._truth: bytes | None = None  # this instant's sim/truth, published once the ack is in
        self._last_refusal = ""  # why the last operator or steering command was refused
        self._finished = False
        self._level = dg.STALE
        self._warn_until_ns = 0  # sim time until which an answer timeout keeps the level at WARN
        self._message = "waiting for kite-sensors, the controller and the operator"
        self.stats: dict[str, Any] = {
            "instants": 0, "samples": 0, "sets_released": 0, "answers": 0, "answer_timeouts": 0,
            "unanswered_sets": 0, "late_answers": 0, "unsolicited_commands": 0, "rejected_commands": 0,
            "watchdog_commands": 0,
            "missing_watchdog_commands": 0,  # watchdog commands predicted (kite_msgs_py.watchdog) that did not come
            "overridden_power_settings": 0,  # operator power settings the pumping cycle did not fly
            "stray_acks": 0, "wind_requests": 0, "bad_messages": 0, "callback_errors": 0,
            "link_lost_sets": 0,  # released in simulation.link_outage: no answer from the ground waited for
            # with ros.actuator: the bridge's outputs taken for them (the fallback's), and the
            # sets of the outage for which none came within the wait (before its takeover)
            "link_outage_commands": 0, "link_outage_silent": 0,
            # ros.realtime: instants begun more than REALTIME_LATE_NS after their wall time
            # (the sim fell behind: a stall, a starved CPU) and the largest lag [ms]
            "realtime_late_instants": 0, "realtime_lag_ms_max": 0.0,
            # sim-time lockstep: answers whose telemetry's set_age is not the set's release
            # instant minus its stamp, i.e. the controller answered before it had taken that
            # instant's /clock, and the largest such lag [ms] (_check_set_age)
            "stale_clock_answers": 0, "stale_clock_ms_max": 0.0,
            # release instants: waits for /clock's acknowledgement, the longest [ms], timeouts
            "clock_ack_waits": 0, "clock_ack_ms_max": 0.0, "clock_ack_timeouts": 0,
            # every _TRUTH_ACK_EVERY samples: waits for sim/truth's readers (the recorder), the
            # longest [ms], and waits given up after _TRUTH_ACK_MAX_NS
            "truth_ack_waits": 0, "truth_ack_ms_max": 0.0, "truth_ack_timeouts": 0,
        }
        # 8 bytes an answer (a list of ints held 36: 4 MB over a 3-h run; docs/performance.md, "Soak")
        self.command_latency_ns = array.array("q")
        # where the run's wall time goes
        self.wall_ns = {"ack": 0, "answers": 0, "wind": 0, "step": 0, "publish": 0, "clock_ack": 0, "truth_ack": 0}
        self._phase_since = 0
        self.status = "starting"
        self.status_reason = ""
        self.exit_code = 0
        n.get_logger().info(
            f"kite-plant ready: {self.settings.duration:g} s, actuation latency {self.settings.actuation_latency:g} s, "
            f"turbulence {self.turbulence.model}, {'realtime' if self.ros.realtime else 'sim-time lockstep'}")

    # ------------------------------------------------------------------ plant construction
    def _build_plant(self) -> bool:
        """Construct the plant (its constructor asks the wind model once); False when
        the wind for that first call has to be fetched first."""
        from kite_sim.plant import KitePlant

        wind = self.remote if self.remote is not None else make_wind(self.wind_config, self.turbulence)
        try:
            plant = KitePlant(self.plant_config, wind)
        except NeedSegment as need:
            self._request_wind(need, 0, "construct")
            return False
        plant.set_controls(steering=0.0, reel_speed=0.0)
        # the operator's power setting and the winch are set by the first instant, which
        # _start begins right after this
        self.plant = plant
        return True

    def _reel_target(self) -> float:
        """The operator's reel speed, ``simulation.reel_speed`` until one arrives [m/s]."""
        target = self._operator["reel_speed"]
        return self.settings.reel_speed if target is None else target

    # ------------------------------------------------------------------ callbacks
    def _guard(fn):  # noqa: N805 - decorator: a callback never kills the node
        def wrapper(self, *args):
            try:
                fn(self, *args)
            except Exception as exc:  # noqa: BLE001
                self.stats["callback_errors"] += 1
                self.node.get_logger().error(f"{fn.__name__}: {exc!r}", throttle_duration_sec=1.0)
        wrapper.__name__ = fn.__name__
        return wrapper

    @_guard
    def _on_power(self, data: bytes) -> None:
        self._operator_value("power_setting", data)

    @_guard
    def _on_reel(self, data: bytes) -> None:
        self._operator_value("reel_speed", data)

    def _operator_value(self, name: str, data: bytes) -> None:
        value = float64_from_cdr(data)
        why = control_error(name, value)
        if why is not None:
            self._reject(f"command ignored: {why}")
            return
        if name == "power_setting" and self.winch.power is not None:
            # the pumping cycle owns the power setting from reel_start: say so rather than drop it silently
            self.stats["overridden_power_settings"] += 1
            self.node.get_logger().warning(
                f"kite/power_setting {value!r} ignored: the pumping winch sets the power setting from "
                f"simulation.reel_start on (its reel-out value is {self.winch.power_out!r})", throttle_duration_sec=1.0)
        if name == "reel_speed" and self.settings.winch == "pumping" and not value > 0.0:
            # the pumping winch's largest reel-out speed: 0 or less and it never reels out again, no
            # cycle and no word (in-process such a run is refused; a review)
            self.node.get_logger().warning(
                f"winch/reel_speed {value!r}: the pumping winch takes it as its largest reel-out speed, so it "
                "stops reeling out (no more cycles); send a speed > 0 to pump again", throttle_duration_sec=1.0)
        # taken at the next instant (_begin_instant), as every input of the lockstep: applied
        # mid-instant it would change what is flown after this instant's truth was recorded
        self._operator[name] = value

    def _reject(self, why: str) -> None:
        """Count a refused command, log it and show it on /diagnostics as WARN for a second of
        sim time (as an unanswered set), unless another status is shown (a timeout's WARN, an
        ERROR, the run's end)."""
        self.stats["rejected_commands"] += 1
        self._last_refusal = why
        self.node.get_logger().warning(why, throttle_duration_sec=1.0)
        if self._level == dg.OK and not self._finished:  # not over a timeout's WARN, nor the final status
            self._level, self._message = dg.WARN, why
            self._warn_until_ns = self.now_ns + 1_000_000_000

    def _steering_of(self, data: bytes) -> float:
        """The steering [rad] a message on the steering input stands for: kite/steering's value,
        or with ``ros.actuator`` (u = (command − offset)/scale of the bridge's map) its
        actuator command's."""
        m = self.actuator_map
        if m is None:
            return float64_from_cdr(data)
        values = float64_multi_array_from_cdr(data) if m.message == "multi_array" else (float64_from_cdr(data),)
        if len(values) != 1:
            raise ValueError(f"{len(values)} values in an actuator command (one expected)")
        return (values[0] - m.offset) / m.scale

    @_guard
    def _on_steering(self, data: bytes) -> None:
        topic = "actuator/command" if self.actuator_map is not None else "kite/steering"
        try:
            value = self._steering_of(data)
        except ValueError as exc:  # malformed: not flown, never fatal
            self.stats["bad_messages"] += 1
            self.node.get_logger().warning(f"bad {topic}: {exc}", throttle_duration_sec=1.0)
            return
        why = control_error("steering", value)
        if why is not None:
            self._reject(f"{topic} ignored: {why}")
            return
        self._steering_fifo.append(value)
        self._check_answers()

    @_guard
    def _on_reference(self, data: bytes) -> None:
        stamp = stamp_from_cdr(data)
        now = monotonic_ns()
        wall = self._awaiting.pop(stamp, None)
        if wall is None:
            if stamp in self._timed_out:
                released = self._timed_out[stamp]
                if released is not None:  # once a set (a repeat is no second late answer); its latency counts too
                    self.stats["late_answers"] += 1
                    self.command_latency_ns.append(now - released)
                    self._timed_out[stamp] = None
            else:  # the answer overtook the sensors' ack of its release: keep it for the ack
                _remember(self._early, stamp, now, 1000)
            return
        self.stats["answers"] += 1
        self.command_latency_ns.append(now - wall)
        self._answered_now()
        self._check_answers()

    def _answered_now(self) -> None:
        """A set released at this instant was answered: the controller's watchdog counts from
        it, as the controller does (kite_msgs_py.watchdog; a set it rejects or, inactive, does
        not answer does not count)."""
        if self._watchdog is not None:
            self._watchdog.used(self.now_ns)

    @_guard
    def _on_tracking(self, data: bytes) -> None:
        try:  # little-endian plain CDR, as rclpy writes it: decoded here (fast)
            stamp, names, pos, _, _ = read_joint_state(data, _TRACKING_NAMES)
            values = dict(zip(names, pos.tolist()))
        except ValueError:  # another encoding (another vendor's controller): rclpy decodes it
            from rclpy.serialization import deserialize_message
            from sensor_msgs.msg import JointState

            stamp, values = cv.scalars_from_msg(deserialize_message(data, JointState))
        if "set_age" in values:  # (a controller that does not send it is not checked)
            self._check_set_age(stamp, values["set_age"])
        if self._cycles <= 0:
            return
        # (bounded: telemetry of sets nobody waits for, late or unsolicited, adds up)
        _remember(self._s_c, stamp, values.get("corrected_path_length", math.nan), 1000)
        self._check_answers()

    def _check_set_age(self, stamp: int, set_age: float) -> None:
        """Sim-time lockstep: the controller answers a set at its release instant (its
        ``/clock`` is taken before the set's parts, see the controller's WaitLoop ``first``),
        so the ``set_age`` it reports must be the release instant minus the stamp, as in the
        in-process loop. Otherwise it answered on an older ``/clock`` (one delivered after
        the set, or lost to a best-effort reader; :meth:`_clock_acknowledged` keeps that from
        happening to a reliable one): its measured dead time and watchdog then differ from
        the in-process loop's. Counted, and logged once as a warning. With
        ``ros.realtime`` the controller may run on the wall clock (kite-clock-bridge), where
        its ages are its own."""
        release = self._release_ns.get(stamp)
        if release is None or self.ros.realtime or stamp in self._timed_out:  # (a late answer is counted as one)
            return
        lag_ms = ((release - stamp) * 1e-9 - set_age) * 1e3 if math.isfinite(set_age) else math.inf
        if abs(lag_ms) <= 1e-6:  # within 1 ns: the float64 seconds of an integer age
            return
        first = self.stats["stale_clock_answers"] == 0
        self.stats["stale_clock_answers"] += 1
        if math.isfinite(lag_ms):  # (NaN: the controller had no clock at all; the count says it)
            self.stats["stale_clock_ms_max"] = max(self.stats["stale_clock_ms_max"], abs(lag_ms))
        if first:
            self.node.get_logger().warning(
                f"the controller answered the set stamped {stamp} ns, released at t = {release * 1e-9:.6f} s, "
                f"with set_age {set_age!r} s (its clock {lag_ms:.3f} ms behind the release): this run may differ "
                "from the in-process loop from here on")

    def _tracking_missing(self) -> bool:
        return self._cycles > 0 and any(s not in self._s_c for s in self._released_now if s not in self._timed_out)

    def _cycles_done(self) -> bool:
        """ClosedLoop's rule (:class:`kite_sim.runner.CycleCounter`) over the sets answered at
        this instant, in release order (with none answered it cannot change)."""
        for stamp in self._released_now:
            if stamp not in self._timed_out:
                self._cycle_counter.observe(stamp, self._s_c.pop(stamp, math.nan))
        return self._cycle_counter.done

    @_guard
    def _on_ack(self, data: bytes) -> None:
        try:
            stamp, names, pos, vel, eff = read_joint_state(data, _ACK_NAMES)
            if names != topics.SIM_ACK_NAMES:
                raise ValueError(f"unexpected names {names[:3]}...")
        except ValueError as exc:
            self.stats["bad_messages"] += 1
            self.node.get_logger().warning(f"bad sim/ack: {exc}", throttle_duration_sec=1.0)
            return
        if pos[_ACK["hello"]] == 1.0:
            self._add_wind(pos, eff)
            self._sensors_ready = True
            return
        if stamp != self.now_ns:
            self.stats["stray_acks"] += 1
            return
        if self.phase == "wind":
            self._add_wind(pos, eff)
            self._wind_arrived()
            return
        if self.phase != "ack":
            self.stats["stray_acks"] += 1
            return
        self._add_wind(pos, eff)
        nr = int(pos[_ACK["next_release_ns"]])
        self._next_release_ns = nr if nr >= 0 else None
        pairs = vel.reshape(-1, 2) if vel.size else np.empty((0, 2))
        self._released_now = []
        self._outage_outputs = 0
        for s, wall in pairs:
            s = int(s)
            self._released_now.append(s)
            self.stats["sets_released"] += 1
            _remember(self._release_ns, s, self.now_ns, 1000)
            if self.outage_ns is not None and self.outage_ns[0] <= self.now_ns < self.outage_ns[1]:
                self._released_now.pop()  # lost with the link: nobody answers it (nor counts its s_c)
                self.stats["link_lost_sets"] += 1
                # the kite's computer answers it, once its bridge flies the fallback: waited for
                # as long as an answer (ros.realtime: half a sample period), so that its command
                # acts at the set's instant as the in-process loop's does, not at the next one
                self._outage_outputs += self._fallback_on_board
                continue
            if self.ros.expect_answers:
                self._commands.append([self.now_ns + self.actuation_ns, None])
                early = self._early.pop(s, None)
                if early is None:
                    self._awaiting[s] = int(wall)
                else:
                    self.stats["answers"] += 1
                    self.command_latency_ns.append(early - int(wall))
                    self._answered_now()
        self._mark("answers")
        self._publish_sample()
        self._deadline_ns = monotonic_ns() + self._answer_wait_ns()
        self._check_answers()

    def _add_wind(self, pos, eff) -> None:
        if self.remote is None or not eff.size:
            return
        if pos[_ACK["segment"]] == 1.0:
            need = self._wind_need
            if need is None:
                return
            # a writable copy: numba compiles (slowly, and differently) for read-only buffers
            seg = WindSegment.make(self.wind_config, float(pos[_ACK["segment_t0"]]), float(pos[_ACK["segment_dt"]]),
                                   eff.reshape(-1, 3).copy())
            self.remote.prepare(need.t0, need.t1, None if np.isnan(need.position).all() else need.position,
                                None if math.isnan(need.airspeed) else need.airspeed, seg)
        else:
            first = int(pos[_ACK["gust_first"]])
            if first >= 0:
                self.remote.add_grid(first, eff.reshape(-1, 3))

    # ------------------------------------------------------------------ the instant
    def _answer_wait_ns(self) -> int:
        wait = self.ros.answer_timeout
        if self.ros.realtime:
            wait = min(wait, 0.5 * self.grid.period_ns * 1e-9)
        return ns_from_seconds(wait)

    def _apply_due(self) -> None:
        while self._commands and self._commands[0][0] <= self.now_ns and self._commands[0][1] is not None:
            self.plant.set_controls(steering=self._commands.popleft()[1])

    def _mark(self, phase: str) -> None:
        t = monotonic_ns()
        if self.phase in self.wall_ns:
            self.wall_ns[self.phase] += t - self._phase_since
        self._phase_since = t
        self.phase = phase

    def _publish_sample(self) -> None:
        """This instant's sim/truth (and sim/tether), held back until the ack is in."""
        if self._truth is not None:
            self._publish_timed(self._pub_truth, self._truth)
            self._truth = None
        if self._tether is not None:
            self._publish_timed(self._pub_tether, self._tether)
            self._tether = None

    def _publish_timed(self, pub, data: bytes) -> None:
        """Publish outside ``_begin_instant``; the time counts as "publish", not as the phase."""
        t = monotonic_ns()
        pub.publish(data)
        dt = monotonic_ns() - t
        self.wall_ns["publish"] += dt
        self._phase_since += dt

    def _begin_instant(self) -> None:
        try:
            self._begin_instant_unguarded()
        except Exception as exc:  # noqa: BLE001 - left half-done, the lockstep would wait for ever
            self._end_on_error("instant", exc)

    def _end_on_error(self, what: str, exc: Exception) -> None:
        """A step of the lockstep failed: end the run with status error and the reason (a
        half-done instant would stall the graph, an escaped exception kill the process)."""
        self.stats["callback_errors"] += 1
        self.exit_code = 3
        self._finish_run("error", f"{what} t = {self.now_ns * 1e-9:.3f} s failed: {exc!r}")

    def _begin_instant_unguarded(self) -> None:
        t_begin = monotonic_ns()
        self._mark("instant")
        now = self.now_ns
        self.stats["instants"] += 1
        power = self._operator["power_setting"]
        if power is not None:
            power = self.winch.power_setting(power)  # the pumping winch's, once it runs the cycle
        if power is not None and power != self.plant.power_setting:
            self.plant.set_controls(power_setting=power)
        self.winch.set_for_instant(self.plant, now, self._reel_target())  # as ClosedLoop
        if self.ros.realtime:
            # commands that came after the instant they answer had finished (a late answer, a
            # second output of kite-actuator-bridge for one set at a hand-back, its fail-safe's
            # own): flown now, as a kite would. Left queued, each would fill the next answer's
            # slot, and every command after it would fly an instant late (a review). Nothing that
            # answers this instant can have come yet: its /clock goes out below
            self._queue_unasked()
        self._apply_due()
        if self._watchdog is not None and self._watchdog.due(now):
            # the controller's watchdog sends a command at this instant, before this instant's
            # answers (kite_msgs_py.watchdog): its slot comes first, the answers' after it
            self._commands.append([now + self.actuation_ns, None])
            self.stats["watchdog_commands"] += 1
        sampled = now == self.grid.sample_time_ns(self._grid_index)
        values = np.zeros(len(topics.SIM_STATE_NAMES))
        if self._clock_ns != now:  # first: everything of this instant is logged at `now`
            self._pub_clock.publish(cv.cdr_clock(now))
            self._clock_ns = now
        if sampled:
            if self._truth_wait_due():
                self._truth_acknowledged(now)
            self.stats["samples"] += 1
            while self.grid.sample_time_ns(self._grid_index) <= now:
                self._grid_index += 1
            s = self.plant.sample()
            self.winch.set_after_sample(self.plant, now, self._reel_target(), s)  # as ClosedLoop
            if self.winch.cannot_depower and not self._depower_warned:
                self._depower_warned = True
                self.node.get_logger().warning(
                    f"the pumping winch starts from the operator's power setting {self.winch.power_out!r}, not above "
                    f"simulation.pumping_power_in = {self.settings.pumping_power_in!r}: it will reel in without "
                    "depowering")
            values[0] = 1.0
            values[9:] = np.concatenate((
                [s.time], s.position, s.velocity, s.acceleration, s.wind, s.apparent_wind, s.pod_vector,
                s.attitude, [s.angle_of_attack, s.tether_length], s.ground_force, [float(s.node_count)]))
        # where sets are released (the sensors' next release), and at every sample: with latency
        # a sample releases nothing of its own, but the wait also gives the recorder this
        # instant's /clock (its writer keeps 1) before sim/truth and the wind go out, so they
        # are logged at the sample time (skipping it halved the waits and lost that; reverted)
        if self.ros.expect_answers and (sampled or now == self._next_release_ns):
            self._clock_acknowledged(now)
        self._pub_state.publish(cv.cdr_scalars(now, topics.SIM_STATE_NAMES, values))
        # sim/truth goes out once the ack is in (the plant waits for the controller then, and
        # the sensors have the CPU now); still after this instant's /clock, before the next
        self._truth = (cv.cdr_scalars(now, topics.SIM_TRUTH_NAMES,
                                      sim_truth_values(s, self.plant.reel_speed, self.plant.power_setting,
                                                       self.winch.recovering))
                       if sampled else None)
        if sampled and self._pub_tether is not None:
            self._tether = cv.cdr_path(now, np.vstack((np.zeros((1, 3)), self.plant.positions)))
        self.wall_ns["publish"] += monotonic_ns() - t_begin
        self._phase_since = monotonic_ns()
        self.phase = "ack"
        self._deadline_ns = monotonic_ns() + ns_from_seconds(self.ros.sensors_timeout)
        if self.diag.due(now, self._level):
            self._publish_diagnostics()

    def _count_ack_wait(self, kind: str, since_ns: int) -> int:
        """A wait of ``kind`` ("clock_ack", "truth_ack") begun at ``since_ns`` is over: its
        wall time (out of "publish", inside whose time it ran) and its statistics; returns it [ns]."""
        dt = monotonic_ns() - since_ns
        self.wall_ns[kind] += dt
        self.wall_ns["publish"] -= dt
        self.stats[f"{kind}_waits"] += 1
        self.stats[f"{kind}_ms_max"] = max(self.stats[f"{kind}_ms_max"], dt * 1e-6)
        return dt

    def _clock_acknowledged(self, now: int) -> None:
        """At a release instant, before ``sim/state`` makes the sensors release its sets: wait
        until every reliable reader of ``/clock`` has acknowledged this instant's, so that the
        controller (whose reader kite-fly makes reliable: its ``reliable_clock``) holds it
        before the first part arrives. DDS does not order two writers' samples at one reader,
        and under load the controller took sets before their instant's ``/clock`` or never
        got it (docs/ros.md, "An answer on an older clock"). The ``/clock`` went out before
        the integration step, so the acknowledgement is usually in already (0.17 ms a wait
        on average, with the profile's reader answering heartbeats at once). A timeout
        (``_CLOCK_ACK_WAIT_NS``, 1 s; 0.25 s with ``ros.realtime``) is counted and logged, and the waits pause for
        ``_CLOCK_ACK_PAUSE_NS`` of wall time."""
        from rclpy.duration import Duration

        t = monotonic_ns()
        if t < self._clock_ack_pause_until_ns:
            return
        wait_ns = _CLOCK_ACK_WAIT_REALTIME_NS if self.ros.realtime else _CLOCK_ACK_WAIT_NS
        ok = self._pub_clock.wait_for_all_acked(Duration(nanoseconds=wait_ns))
        self._count_ack_wait("clock_ack", t)
        if not ok:
            # a reader gone without a word (SIGKILL: its lease runs 20 s) or stalled would cost
            # every release the whole wait: pause the waits instead, and try again later
            self.stats["clock_ack_timeouts"] += 1
            self._clock_ack_pause_until_ns = monotonic_ns() + _CLOCK_ACK_PAUSE_NS
            self.node.get_logger().warning(
                f"a reader of /clock did not acknowledge t = {now * 1e-9:.3f} s within {wait_ns * 1e-9:g} s "
                f"(gone or stalled): the sets are released without waiting for it for {_CLOCK_ACK_PAUSE_NS * 1e-9:g} s "
                "of wall time; until then the controller may answer on an older clock (stale_clock_answers)",
                throttle_duration_sec=1.0)

    def _truth_wait_due(self) -> bool:
        """Whether this sample waits for sim/truth's readers (``_truth_acknowledged``): every
        ``_TRUTH_ACK_EVERY`` samples, in sim time, while the release instants do not wait for
        ``/clock``'s readers, i.e. while those waits are paused after one ran out (a reader of
        ``/clock``, the recorder's among them, stopped) or in open loop, where there are none.
        Otherwise each release instant's acknowledged ``/clock`` already shows that the
        recorder's participant is taking samples, and a wait would only sit out the writer's
        next heartbeat (0.1 s; 45 ms a wait on average, 9 % of a 600-s run's wall time)."""
        n = self.stats["samples"]
        if not n or n % _TRUTH_ACK_EVERY or self.ros.realtime:
            return False
        return not self.ros.expect_answers or monotonic_ns() < self._clock_ack_pause_until_ns

    def _truth_acknowledged(self, now: int) -> None:
        """Before a sample, every ``_TRUTH_ACK_EVERY``: wait until every reliable reader of
        ``sim/truth`` (the recorder) has acknowledged all of it. The recorder's readers and
        the writers of the data topics keep 1000 messages (``qos.RELIABLE_DATA``; those of
        /diagnostics 100, the view's 10), and each data topic carries at most one message
        per sample: a recorder stopped
        (SIGSTOP) or descheduled for longer than that had lost the oldest, 418 of 6001 samples
        of a 600-s run with a 2-s stop (docs/ros.md, "Recording"). Now the sim waits for it. Not with
        ``ros.realtime`` (the wall clock does not wait). A wait that runs past
        ``_TRUTH_ACK_MAX_NS`` (a reader gone without a word stays matched for its 20-s lease;
        kite-fly stops a graph whose recorder died) is counted and logged, and the run does
        not wait for sim/truth's readers again."""
        if self._truth_waits_given_up:
            return
        t = monotonic_ns()
        ok = wait_acknowledged(self._pub_truth, _TRUTH_ACK_CHUNK_NS, _TRUTH_ACK_MAX_NS, lambda: bool(self.stop),
                               clock=monotonic_ns)
        dt = self._count_ack_wait("truth_ack", t)
        if dt > _TRUTH_ACK_CHUNK_NS and ok:
            self.node.get_logger().warning(
                f"t = {now * 1e-9:.3f} s: waited {dt * 1e-9:.1f} s for a reader of sim/truth (the recorder) to take "
                "the samples before (stopped or starved?); nothing was lost", throttle_duration_sec=1.0)
        if not ok and not self.stop:
            self.stats["truth_ack_timeouts"] += 1
            self._truth_waits_given_up = True
            self.node.get_logger().warning(
                f"a reader of sim/truth (the recorder) has not acknowledged the samples before t = {now * 1e-9:.3f} s "
                f"within {_TRUTH_ACK_MAX_NS * 1e-9:g} s (gone, stalled, or its shared-memory port dead): the run "
                "goes on without waiting for it again, and the bag may lack samples (bag_missing_samples)")

    def _check_answers(self) -> None:
        if self.phase != "answers":
            return
        if any(s in self._awaiting for s in self._released_now):
            return
        unfilled = self._unfilled()
        if len(self._steering_fifo) < unfilled + self._outage_outputs:
            return
        if self._tracking_missing():
            return
        self._lift_answer_warning()
        self._finish_instant()

    def _lift_answer_warning(self) -> None:
        """An instant answered in time: an answer timeout's WARN lifts once a whole second of sim
        time has passed since it."""
        if self._level == dg.WARN and self.now_ns >= self._warn_until_ns:
            self._level, self._message = dg.OK, "stepping"

    def _unfilled(self) -> int:
        """The command slots of this instant no answer has filled yet."""
        return sum(1 for c in self._commands if c[1] is None)

    def _queue_unasked(self) -> None:
        """The steering messages that fill no slot, to fly ``actuation_latency`` from now:
        first the kite's computer's waited for in a link outage, the rest counted as unsolicited
        (watchdog commands, late answers, extra outputs of the bridge)."""
        while self._steering_fifo:
            if self._outage_outputs:
                self._outage_outputs -= 1
                self.stats["link_outage_commands"] += 1
            else:
                self.stats["unsolicited_commands"] += 1
            self._commands.append([self.now_ns + self.actuation_ns, self._steering_fifo.popleft()])

    def _finish_instant(self) -> None:
        for c in self._commands:  # answers fill the command slots in release order
            if c[1] is None:
                c[1] = self._steering_fifo.popleft()
        self._queue_unasked()
        self._outage_outputs = 0  # (none waited for any more: one that comes later is unsolicited)
        self._apply_due()
        if self._cycles > 0 and self._cycles_done():
            self._finish_run("completed", "")
            return
        if self.now_ns >= self.end_ns:
            self._finish_run("completed", "")
            return
        target = self._next_event_ns()
        if not self.ros.realtime:
            # Everything of this instant is in (ack, answers), so the next instant's /clock can
            # go out now: its delivery overlaps the integration instead of delaying sim/state.
            self._publish_timed(self._pub_clock, cv.cdr_clock(target))
            self._clock_ns = target
        self._step_to(target)

    def _next_event_ns(self) -> int:
        command = self._commands[0][0] if self._commands else None
        return next_instant_ns(self.now_ns, self.end_ns,
                               [self.grid.sample_time_ns(self._grid_index), self._next_release_ns, command,
                                self.winch.event_ns])

    def _step_to(self, target_ns: int) -> None:
        self._mark("step")
        try:
            self.plant.step((target_ns - self.now_ns) * 1e-9)
        except NeedSegment as need:
            self._request_wind(need, target_ns, "step")
            return
        self._mark("stepped")
        self._after_step(target_ns)

    def _after_step(self, target_ns: int) -> None:
        self.now_ns = target_ns
        if self.plant.status != "running":
            self._finish_run(self.plant.status, self.plant.status_reason)
            return
        if self.ros.realtime:
            self.phase = "paused"
            return
        self._begin_instant()

    def _request_wind(self, need: NeedSegment, target_ns: int, what: str) -> None:
        self.stats["wind_requests"] += 1
        self._wind_need = need
        self._pending_step = (target_ns, what)
        values = np.zeros(len(topics.SIM_STATE_NAMES))
        values[2:9] = [1.0, need.t0, need.t1, *need.position, need.airspeed]
        self._pub_state.publish(cv.cdr_scalars(self.now_ns, topics.SIM_STATE_NAMES, values))
        self._resume_phase = "starting" if self.phase == "starting" else "stepped"
        self._mark("wind")
        self._deadline_ns = monotonic_ns() + ns_from_seconds(self.ros.sensors_timeout)

    def _wind_arrived(self) -> None:
        target, what = self._pending_step
        self._pending_step = None
        self._mark(self._resume_phase if what == "construct" else "step")
        if what == "construct":
            # built ahead while the graph comes up, it starts once nothing else is missing (poll)
            if self._build_plant() and not self._start_missing():
                self._start()
            return
        try:
            self.plant.step((target - self.now_ns) * 1e-9)
        except NeedSegment as need:  # still missing (should not happen): ask again
            self._request_wind(need, target, "step")
            return
        self._wind_need = None
        self._mark("stepped")
        self._after_step(target)

    # ------------------------------------------------------------------ start, end
    def _refused_while_waiting(self, missing: list[str]) -> str:
        """"; the last command refused: ..." while the start waits for the operator and one of
        its commands was refused (the status had said only "waiting for the operator", and a
        refused reel speed showed as a start that timed out; a review); else ""."""
        if WAITING_FOR_OPERATOR in missing and self._last_refusal:
            return f"; the last command refused: {self._last_refusal}"
        return ""

    def _start_missing(self) -> list[str]:
        """What the run still waits for before its first instant, in words ([] = ready)."""
        missing = []
        if not self._sensors_ready or self._pub_state.get_subscription_count() < 1:
            missing.append("kite-sensors")
        if self.ros.expect_answers and self.actuator_map is not None and self.node.count_publishers(topics.STEERING) < 1:
            # the bridge's output is there; the ground controller's commands, its input, too
            # (on the wall clock the clock bridge's end of them comes once the controller's has)
            missing.append("the controller's kite/steering (kite-actuator-bridge's input)")
        if self.ros.expect_answers and (self._sub_steering.get_publisher_count() < 1
                                        or self._sub_reference.get_publisher_count() < 1
                                        or self._cycles > 0
                                        and self._sub_tracking.get_publisher_count() < 1):
            missing.append("the controller")
        # the recorder seeing our publisher does not mean our writer has matched its reader
        # yet; samples published before that are lost to it (seen: 68 of 241 in one run)
        if self._pub_truth.get_subscription_count() < self.ros.truth_subscribers:
            missing.append(f"sim/truth readers ({self._pub_truth.get_subscription_count()} of "
                           f"{self.ros.truth_subscribers})")
        if self._pub_clock.get_subscription_count() < self.ros.clock_subscribers:
            missing.append(f"/clock readers ({self._pub_clock.get_subscription_count()} of "
                           f"{self.ros.clock_subscribers})")
        if self.ros.wait_for_operator and any(v is None for v in self._operator.values()):
            missing.append(WAITING_FOR_OPERATOR)
        return missing

    def _start(self) -> None:
        self._wall_start_ns = monotonic_ns()
        self.status = "running"
        self._level, self._message = dg.OK, "stepping"
        self.node.get_logger().info(f"graph ready ({self._pub_clock.get_subscription_count()} /clock subscribers): "
                                    "starting the run at t = 0")
        self._begin_instant()

    def _finish_run(self, status: str, reason: str) -> None:
        self.phase = "done"
        self.status = status
        self.status_reason = reason
        self._wall_end_ns = monotonic_ns()
        values = np.zeros(len(topics.SIM_STATE_NAMES))
        values[1] = 1.0
        try:
            # a sample held for the sensors' ack (which an error end never gets) is counted in
            # the statistics, so recorded too: kite-fly had blamed the recorder for it (a review)
            self._publish_sample()
            self._pub_state.publish(cv.cdr_scalars(self.now_ns, topics.SIM_STATE_NAMES, values))
            self._pub_clock.publish(cv.cdr_clock(self.now_ns))
        except Exception:  # noqa: BLE001 - shutting down
            pass
        if status in ("completed", "crashed", "diverged"):
            self._level, self._message = dg.OK, f"run {status} at t = {self.now_ns * 1e-9:.3f} s"
        else:
            self._level, self._message = dg.ERROR, f"run stopped: {reason}"
        self._publish_diagnostics()
        self._write_stats()
        log = self.node.get_logger()
        (log.info if status in ("completed", "crashed", "diverged", "interrupted") else log.error)(
            f"run {status} at t = {self.now_ns * 1e-9:.3f} s {reason}".rstrip())
        self._finished = True

    def summary(self) -> dict[str, Any]:
        lat = np.array(self.command_latency_ns, dtype=float) * 1e-6
        wall = None
        if self._wall_start_ns is not None:
            wall = (getattr(self, "_wall_end_ns", None) or monotonic_ns()) - self._wall_start_ns
        out = {
            "status": self.status,
            "status_reason": self.status_reason,
            "duration_s": self.now_ns / 1e9,
            "end_ns": self.now_ns,
            "run_wall_s": wall * 1e-9 if wall is not None else None,
            "startup_wall_s": ((self._wall_start_ns or monotonic_ns()) - self._created_ns) * 1e-9,
            "realtime_factor": (self.now_ns / wall) if wall else None,
            "tether_length_end_m": self.plant.tether_length if self.plant is not None else None,
            "plant_steps": self.plant.stats.steps if self.plant is not None else 0,
            "command_latency_ms_median": float(np.median(lat)) if lat.size else None,
            "command_latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
            "command_latency_ms_max": float(lat.max()) if lat.size else None,
            "wall_s_by_phase": {k: v * 1e-9 for k, v in self.wall_ns.items()},
            **self.stats,
            **self.winch.summary(),  # the winch's count (summaries take it from sim/truth)
        }
        return out

    def _write_stats(self) -> None:
        if not self.ros.stats_file:
            return
        path = Path(self.ros.stats_file)
        tmp = path.with_suffix(path.suffix + ".tmp")
        try:
            tmp.write_text(json.dumps(self.summary(), indent=2, sort_keys=True) + "\n")
            tmp.replace(path)
        except OSError as exc:  # a full disk must not keep the finished node spinning
            self.node.get_logger().error(f"could not write ros.stats_file {path}: {exc}")

    def _publish_diagnostics(self) -> None:
        s = self.stats
        values = {
            "sim_time_s": self.now_ns * 1e-9,
            "phase": self.phase,
            "instants": s["instants"],
            "sets_released": s["sets_released"],
            "answers": s["answers"],
            "answer_timeouts": s["answer_timeouts"],
            "unanswered_sets": s["unanswered_sets"],
            "missing_watchdog_commands": s["missing_watchdog_commands"],
            "stale_clock_answers": s["stale_clock_answers"],
            "clock_ack_timeouts": s["clock_ack_timeouts"],
            "truth_ack_timeouts": s["truth_ack_timeouts"],
            "late_answers": s["late_answers"],
            "unsolicited_commands": s["unsolicited_commands"],
            "watchdog_commands": s["watchdog_commands"],
            "rejected_commands": s["rejected_commands"],
            "overridden_power_settings": s["overridden_power_settings"],
            "wind_requests": s["wind_requests"],
            "callback_errors": s["callback_errors"],
            "bad_messages": s["bad_messages"],
            "stray_acks": s["stray_acks"],
            "steering": self.plant.steering if self.plant is not None else 0.0,
            "plant_status": self.plant.status if self.plant is not None else "not built",
        }
        if self.phase == "starting":
            values["waiting_for"] = ", ".join(self._start_missing())
        if self.settings.winch == "pumping":
            w = self.winch
            values["winch_phase"] = ("before reel_start" if w.phase is None
                                     else "in, recovering" if w.recovering else w.phase)
            values["pumping_reel_in_recoveries"] = w.recoveries
        self.diag.publish(self.now_ns, self._level, self._message, values)

    # ------------------------------------------------------------------ polling
    def poll(self) -> float | None:
        """Start-up, timeouts and real-time pacing; returns how soon to poll again [s]."""
        now_wall = monotonic_ns()
        if self.phase == "starting":
            missing = self._start_missing()
            if self.plant is None and (self.remote is None or not self.remote.hinted) and "kite-sensors" not in missing:
                # built while the graph comes up (~0.4 s), not after the operator's start signal: on
                # the wall clock (kite-fly --realtime --wall-clock) the controller, activated just
                # before that signal, waits only for the first set. (A wind model that needs the
                # kite's position, full Dryden, asks for its first segment at construction: that
                # plant is built at the start, as before.)
                if not self._build_plant():  # it asked kite-sensors for wind: the answer resumes here
                    return 0.02
                missing = self._start_missing()  # after the build's ~0.4 s
            if not missing:
                if self.plant is not None or self._build_plant():
                    self._start()
            elif now_wall - self._created_ns > ns_from_seconds(self.ros.start_timeout):
                self.exit_code = 3
                self._finish_run("error", f"graph not ready after {self.ros.start_timeout:g} s (waiting for "
                                 f"{', '.join(missing)}){self._refused_while_waiting(missing)}")
            else:
                # what it waits for, said as soon as that changes (kite-fly --wall-clock activates
                # the controller once only the operator is missing) and every second of wall time
                # while it stands (sim time stands at 0 until the run starts)
                message = "waiting for " + ", ".join(missing) + self._refused_while_waiting(missing)
                changed = message != self._message
                self._message = message
                if self.diag.due_wall(self._level) or changed:
                    self._publish_diagnostics()
            return 0.02
        if self.phase == "paused":
            due = self._wall_start_ns + self.now_ns
            if now_wall >= due:
                self._note_realtime_lag(now_wall - due)
                self._begin_instant()
                return None
            return (due - now_wall) * 1e-9
        if self.phase in ("ack", "answers", "wind") and self._deadline_ns is not None and now_wall > self._deadline_ns:
            if self.phase == "answers" and self._only_outage_outputs_lacking():
                # the bridge has not taken over yet: no answer was due from the ground, so no
                # timeout (and a timeout's WARN of before lifts as in _check_answers)
                got = len(self._steering_fifo) - self._unfilled()
                self.stats["link_outage_silent"] += max(0, self._outage_outputs - got)
                self._outage_outputs = got  # (those that came: the kite's computer's, counted so)
                self._lift_answer_warning()
                try:
                    self._finish_instant()
                except Exception as exc:  # noqa: BLE001 - end the run, do not die
                    self._end_on_error("instant", exc)
            elif self.phase == "answers":
                try:
                    self._answer_timeout()
                except Exception as exc:  # noqa: BLE001 - end the run, do not die
                    self._end_on_error("answer timeout at", exc)
            else:
                self.exit_code = 3
                self._finish_run("error", f"kite-sensors did not answer instant t = {self.now_ns * 1e-9:.3f} s "
                                 f"within {self.ros.sensors_timeout:g} s")
            return None
        if self.phase in ("ack", "answers", "wind") and self._deadline_ns is not None:
            # woken at the deadline, not up to a wait period (50 ms) after it: on the wall clock
            # a wait of half a sample period had then taken the whole period, and the sim fell
            # behind by ~5 ms an instant while the bridge's fail-safe sent nothing per set
            return (self._deadline_ns - now_wall) * 1e-9
        return None

    def _note_realtime_lag(self, lag_ns: int) -> None:
        """--realtime: an instant begins ``lag_ns`` after its wall time. Beyond
        :data:`REALTIME_LATE_NS` the sim has fallen behind (a stall, a starved CPU) and the
        instants now come in a burst: counted, the largest lag kept, and said (once a second)."""
        if lag_ns > REALTIME_LATE_NS:
            self.stats["realtime_late_instants"] += 1
            self.node.get_logger().warning(
                f"--realtime: t = {self.now_ns * 1e-9:.3f} s began {lag_ns * 1e-9:.3f} s behind the wall clock "
                "(the sim could not keep up; it catches up at once)", throttle_duration_sec=1.0)
        self.stats["realtime_lag_ms_max"] = max(self.stats["realtime_lag_ms_max"], lag_ns * 1e-6)

    def _only_outage_outputs_lacking(self) -> bool:
        """Whether this instant waits for nothing but the kite's computer's outputs in a link
        outage (:attr:`_outage_outputs`)."""
        if not self._outage_outputs or any(s in self._awaiting for s in self._released_now) or self._tracking_missing():
            return False
        return len(self._steering_fifo) >= self._unfilled()

    def _answer_timeout(self) -> None:
        no_telemetry = [s for s in self._released_now
                        if self._cycles > 0 and s not in self._awaiting and s not in self._s_c]
        for s in no_telemetry:  # answered but without telemetry: no s_c for the cycle count
            self._s_c[s] = math.nan
        missing = [s for s in self._released_now if s in self._awaiting]
        unfilled = self._unfilled()
        lacking = max(0, unfilled - len(self._steering_fifo))
        self.stats["answer_timeouts"] += 1
        # a command slot lacking beyond the sets unanswered is a predicted watchdog command that
        # did not come: no set of them (it had counted as one, and said "did not answer 1 set(s)"
        # with every set answered; a review)
        watchdog_missing = max(0, lacking - len(missing))
        self.stats["unanswered_sets"] += len(missing)
        self.stats["missing_watchdog_commands"] += watchdog_missing
        if self._watchdog is not None and watchdog_missing:
            # a watchdog command predicted here did not come: the controller's watchdog is not
            # running (inactive, gone), so expect none until it answers again (one that only
            # rejected a set still counts from its last answer, and its commands still come)
            self._watchdog.restart()
        for s in missing:
            # (bounded: a controller that never answers must not grow it for ever)
            _remember(self._timed_out, s, self._awaiting.pop(s), 10_000)
        # drop the slots no answer will fill (the newest); the plant goes on with the held command
        # (chosen first, then removed: a deque must not change while it is iterated)
        drop = []
        for c in reversed(self._commands):
            if len(drop) >= lacking:
                break
            if c[1] is None:
                drop.append(id(c))
        if drop:
            self._commands = collections.deque(c for c in self._commands if id(c) not in drop)
        self._level = dg.WARN
        self._warn_until_ns = self.now_ns + 1_000_000_000
        if missing or lacking or not no_telemetry:
            what = [f"did not answer {len(missing)} set(s)"] if missing or not watchdog_missing else []
            if watchdog_missing:
                what.append(f"sent no watchdog command where one was due ({watchdog_missing}: its watchdog not running?)")
            self._message = (f"controller {' and '.join(what)} within {self._answer_wait_ns() * 1e-9:g} s (last at "
                             f"t = {self.now_ns * 1e-9:.3f} s); going on with the held command")
            if no_telemetry:
                self._message += f"; no tracking telemetry for {len(no_telemetry)} answered set(s)"
        else:
            self._message = (f"no tracking telemetry within {self._answer_wait_ns() * 1e-9:g} s for "
                             f"{len(no_telemetry)} answered set(s) (last at t = {self.now_ns * 1e-9:.3f} s): "
                             "they do not count for simulation.cycles")
        self.node.get_logger().warning(self._message, throttle_duration_sec=1.0)  # (once a second at most)
        self._publish_diagnostics()
        self._finish_instant()

    # ------------------------------------------------------------------ main loop
    def _wake(self):
        """The subscriptions worth waking up for (None: all). While it waits for the ack, only
        the ack can move the instant on; while it waits for answers, only the reference of a
        set not answered yet, or else a missing steering message. Everything else that came
        meanwhile (answers that overtook the ack, operator commands) is taken at the same
        wake-up: one wake-up per message the instant needs, not one per message."""
        if self.phase in ("ack", "wind"):
            return self._wake_ack
        if self.phase == "answers":
            if any(s in self._awaiting for s in self._released_now):
                return self._wake_reference
            if self._cycles > 0 and self._tracking_missing():
                unfilled = self._unfilled()
                if len(self._steering_fifo) < unfilled:
                    return None  # steering and telemetry both missing: wake for either
                return self._wake_tracking
            return self._wake_steering
        return None

    def run(self, executor) -> int:
        self._wake_ack, self._wake_reference = (self._sub_ack,), (self._sub_reference,)
        self._wake_steering = (self._sub_steering,)
        self._wake_tracking = (self._sub_tracking,) if self._sub_tracking is not None else None
        spin(executor, lambda: bool(self.stop) or (self._finished and self.ros.exit_when_done), self.poll,
             wake=self._wake)
        if not self._finished:
            self.status, self.status_reason = "interrupted", "stopped by a signal"
            # a sample taken while the plant waited for the sensors' ack: counted in the
            # statistics, so recorded too (kite-fly compares the two)
            self._publish_sample()
            self._write_stats()
        # let the final messages reach their subscribers before the process goes; 1 s in all
        # (a dead subscriber stays matched, and acks nothing, until its lease ends)
        from rclpy.duration import Duration

        begin_ns = monotonic_ns()
        end_ns = begin_ns + 1_000_000_000
        unacked = []
        for name, pub in ((topics.SIM_STATE, self._pub_state), (topics.CLOCK, self._pub_clock),
                          (topics.SIM_TRUTH, self._pub_truth), (topics.SIM_TETHER, self._pub_tether)):
            if pub is None:  # no sim/tether asked for
                continue
            try:
                if not pub.wait_for_all_acked(Duration(nanoseconds=max(0, end_ns - monotonic_ns()))):
                    unacked.append(name)
            except Exception:  # noqa: BLE001 - a publisher already gone
                unacked.append(name)
        waited = (monotonic_ns() - begin_ns) * 1e-9
        try:
            self.node.get_logger().info(f"last messages acknowledged by every subscriber in {waited:.3f} s"
                                        if not unacked else
                                        f"last messages on {', '.join(unacked)} not acknowledged by every "
                                        f"subscriber within {waited:.3f} s (a subscriber gone, or Fast DDS's "
                                        "3-s default heartbeat: kite-fly's nodes use kite_sim/fastdds_profile.xml)")
        except Exception:  # noqa: BLE001 - shutting down
            pass
        return self.exit_code


def main(argv: list[str] | None = None) -> int:
    """Console script ``kite-plant`` (``--ros-args --params-file run.yaml -p plant.kite.mass:=14``)."""
    return node_main("kite-plant", __doc__, argv, PlantNode, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
