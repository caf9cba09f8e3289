"""``kite-controller``: the ROS 2 node around the ROS-free tracking controller.

Thin glue: everything the law does lives in :mod:`kite_controller` (the same objects the
in-process runner flies); this node only

* subscribes the five measurement topics (relative names, so ``--ros-args -r __ns:=/kite1``
  moves them), matches them by exact stamp with :class:`kite_msgs_py.sync.StampSynchronizer`
  and answers every complete set from the callback that completes it with exactly one
  ``kite/steering`` and one ``kite/controller/reference`` (stamped with the set's stamp),
  then the telemetry (``kite/controller/tracking``, ``kite/controller/weights``);
* rejects and counts a set with a non-finite value or a non-unit quaternion (no command);
  on a wall clock (hardware) it drops a part stamped too far from its own clock before the
  synchroniser (``stamp_check``), and its measurement subscriptions take rclpy's QoS
  overrides (a best-effort driver); ``/diagnostics`` says why no set completes;
* runs a watchdog on the node clock (wall or sim time): with no usable set for
  ``measurement_timeout`` it reports ERROR on ``/diagnostics`` and publishes
  ``controller.stale(now)``'s steering (``on_stale``: hold or ramp to neutral), for at most
  ``stale_command_limit`` when that is > 0 (then nothing, so that a kite's actuator bridge
  hands the kite to its fallback controller); it resumes by itself when data return;
* is a managed (lifecycle) node: it answers only while **active**. By default
  (``autostart`` false, as ROS 2 lifecycle nodes come up) it starts unconfigured, receives
  but does not answer (counted as ``sets_ignored_inactive``), and flies once a ground
  station or operator sends ``configure`` and ``activate`` on ``~/change_state``
  (lifecycle_msgs/srv/ChangeState; ``kite-operator fly``); with ``-p autostart:=true`` it
  configures and activates itself at start-up (kite-fly's sim-time graph). A node started on
  its defaults, or by a launch file whose parameters file is missing (launch_ros only warns,
  ros2/launch_ros#401), does not steer a kite by itself.
  Each activation starts a fresh controller (the reference is acquired where the kite is:
  farther than ``acquire_move_distance`` from it, the curve is moved through the kite and
  carried home at ``reference_slew_rate``); ``deactivate`` stops the commands at once and
  hands the kite back;
* declares every field of the controller's config dataclass as a ROS parameter whose
  descriptor (description, unit, range) is generated from the field's ``param()`` metadata,
  and validates every value with the config machinery, so a bad value is refused with
  the config's one-line reason (``ConfigError``) at run time and ends the process with
  that line and exit code 2 at start-up.

Run it as ``kite-controller --ros-args -r __ns:=/kite1 --params-file my.yaml`` (see
``docs/controller_node.md``).
"""

from __future__ import annotations

import collections
import dataclasses
import gc
import math
import statistics
import sys
import threading
import time
import typing
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
from nav_msgs.msg import Path
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from kite_msgs_py import conversions, diagnostics, qos, topics
from kite_msgs_py.config import ConfigError, constraint_text
from kite_msgs_py.config import parameters_markdown as config_parameters_markdown
from kite_msgs_py.frames import quaternion_is_unit
from kite_msgs_py.measurement import MeasurementSet, ns_from_seconds
from kite_msgs_py.rosnode import init_rclpy
from kite_msgs_py.sync import StampSynchronizer, pending_capacity
from kite_msgs_py.watchdog import LockstepWatchdog, stale_commands_over, watchdog_period_s

from . import CONTROLLERS, OK, TrackingConfig, config_class, make_controller
from .controller import MOVE_FIELDS, RETARGET_FIELDS, CurveAnnouncer, ReferenceSchedule, set_age_value
from .supervisor import ModelPredictiveSupervisor, supervised

__all__ = ["NODE_NAME", "STATUS_NODE", "StartupError", "ControllerNode", "parameter_descriptors",
           "parameters_markdown", "main"]

#: Default node name (``-r __node:=other`` renames it).
NODE_NAME = "kite_controller"
#: Node part of the diagnostic status name: ``kitetrack/controller``.
STATUS_NODE = "controller"
#: Diagnostics at least this often [s of the node clock].
DIAGNOSTICS_PERIOD_S = 1.0
#: in sim time a sample waits this long [s of wall time] at most for a supervisor choice that
#: is not ready: a normal choice takes < 1 s even on a loaded machine, so this changes no bag,
#: but a hung worker costs the run 30 s per choice (counted in supervisor_late_plans) instead of
#: stalling the lockstep for good (kite-fly gives up after 60 s without progress)
SIM_TIME_PLAN_WAIT_S = 30.0
#: Without a measurement part for this long [ns of wall time] the node wakes for every
#: message again (``/clock`` included, so the watchdog runs on time).
_IDLE_NS = 250_000_000

_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1
#: stamp_check: a stamp may lead the node's clock by one period, and by at least this much
#: (clock synchronisation across machines, NTP: a few ms) [ns]
_MIN_LEAD_NS = 20_000_000
#: the stamp rule of ``stamp_check``, as the log and /diagnostics say it
_STAMP_RULE = ("on a wall clock parts must be stamped with this machine's clock, at most measurement_timeout "
               "behind it and one period ahead (stamp_check; synchronise the drivers' clocks, or lower their latency)")
_TYPE_TEXT = {float: "a floating-point number", int: "an integer", str: "a string", bool: "true or false"}
_ROS_TYPE = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
             str: ParameterType.PARAMETER_STRING, bool: ParameterType.PARAMETER_BOOL}

#: Telemetry of an answer whose controller raised: nothing defined, the command held.
_ERROR_TELEMETRY = {**{name: math.nan for name in topics.TRACKING_NAMES}, "command_held": 1.0}


#: the interpreter's thread switch interval while a supervisor plans beside the data path [s]
PLANNER_SWITCH_INTERVAL_S = 0.0005
#: [live planner workers in this process, the switch interval before the first]: nodes that
#: share a process (tests, a composed launch) restore it only when the last worker goes
_PLANNERS: list = [0, None]


class StartupError(RuntimeError):
    """A parameter given at start-up is invalid; the message is one line naming it."""


# ---------------------------------------------------------------------------- descriptors
def parameter_descriptors(cls: type[TrackingConfig]) -> list[tuple[str, Any, type, ParameterDescriptor]]:
    """(name, default, Python type, descriptor) of every field of the config class ``cls``,
    from its ``param()`` metadata: the description carries the doc and unit,
    ``additional_constraints`` the exact range (strict bounds included) and
    Floating­PointRange / IntegerRange the closed hull of it (rclpy checks only closed
    ranges; the config check, which runs first, enforces strictness)."""
    hints = typing.get_type_hints(cls)
    out = []
    for row in cls.describe():
        name, default = row["name"], row["default"]
        kind = hints[name]
        unit = row.get("unit") or ""
        d = ParameterDescriptor(
            name=name, type=_ROS_TYPE[kind],
            description=row.get("doc", "") + (f" [{unit}]" if unit and unit != "-" else ""),
            additional_constraints=constraint_text(row, row["default"]) + (f" [{unit}]" if unit else ""))
        lo = row["ge"] if row.get("ge") is not None else row.get("gt")
        hi = row["le"] if row.get("le") is not None else row.get("lt")
        if kind is float and (lo is not None or hi is not None):
            d.floating_point_range = [FloatingPointRange(
                from_value=float(lo) if lo is not None else -math.inf,
                to_value=float(hi) if hi is not None else math.inf, step=0.0)]
        elif kind is int and (lo is not None or hi is not None):
            ilo = _INT64_MIN if lo is None else (int(row["ge"]) if row.get("ge") is not None
                                                 else math.floor(row["gt"]) + 1)
            ihi = _INT64_MAX if hi is None else (int(row["le"]) if row.get("le") is not None
                                                 else math.ceil(row["lt"]) - 1)
            d.integer_range = [IntegerRange(from_value=ilo, to_value=ihi, step=0)]
        out.append((name, default, kind, d))
    return out


def parameters_markdown(cls: type[TrackingConfig]) -> str:
    """The parameter table of ``docs/controller_node.md`` for config class ``cls``, from the
    same metadata as the descriptors (the docs test checks that the page holds it)."""
    return config_parameters_markdown(cls)


def _qos_fix(topic: str, kind: str) -> str:
    """What to do about a publisher on ``topic`` (resolved) whose ``kind`` of QoS policy cannot match."""
    if kind == "RELIABILITY":
        return f"the subscription is reliable: set qos_overrides.{topic}.subscription.reliability: best_effort"
    return "docs/interface.md, QoS"


#: the QoS policies the measurement subscriptions take overrides for, and the values allowed
_QOS_OVERRIDES = {"reliability": ("reliable", "best_effort"), "history": ("keep_last", "keep_all"), "depth": None}


def _check_qos_overrides(overrides: dict[str, Any], ours: tuple[str, ...]) -> None:
    """StartupError, one line, for a QoS override of a measurement subscription (names
    starting with one of ``ours``) that rclpy would not apply (another policy, a typo) or
    would fail on with a traceback (a value that is not a policy's, a depth below 1)."""
    for name, value in sorted(overrides.items()):
        prefix = next((p for p in ours if name.startswith(p)), None)
        if prefix is None:
            continue
        policy = name[len(prefix):]
        if policy not in _QOS_OVERRIDES:
            raise StartupError(f"parameter {name} is not allowed: kite-controller takes QoS overrides of "
                               f"{', '.join(_QOS_OVERRIDES)} for its measurement subscriptions")
        allowed = _QOS_OVERRIDES[policy]
        if allowed is None:
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 10**6:
                raise StartupError(f"parameter {name} = {value!r} is out of range: must be an integer >= 1 and "
                                   "<= 1000000")
        elif value not in allowed:
            raise StartupError(f"parameter {name} = {value!r} is not allowed: must be one of "
                               f"{', '.join(repr(a) for a in allowed)}")


def _choices(cls: type[TrackingConfig] | None, name: str) -> tuple:
    """The allowed values of the config field ``name`` of ``cls`` (empty: any)."""
    fields = {f.name: f for f in dataclasses.fields(cls)} if cls is not None else {}
    return tuple(fields[name].metadata.get("choices") or ()) if name in fields else ()


def _controller_descriptor() -> ParameterDescriptor:
    return ParameterDescriptor(
        name="controller", type=ParameterType.PARAMETER_STRING, read_only=True,
        description="steering law; chooses which config's parameters are declared (fixed at start-up)",
        additional_constraints="one of " + ", ".join(CONTROLLERS))


def _invalid_value(name: str, value: Any, cls: type[TrackingConfig] | None, exc: Exception) -> StartupError:
    """The one-line start-up error for a value rclpy's descriptor range refused: the config's
    own text (name, value, allowed range, unit) where the config refuses it too."""
    if cls is not None:
        try:
            cls.from_dict({name: value})
        except ConfigError as err:
            return StartupError(str(err))
    return StartupError(f"parameter {name} = {value!r} is invalid: {exc}")


def _node_refuses(config: TrackingConfig, models: dict | None = None) -> str | None:
    """Why this node cannot fly ``config`` (None: it can): the model-predictive supervisor
    needs a prediction model of the kite, which the node reads from ``supervisor_model``
    (once per path: ``models`` caches what was read)."""
    if supervised(config):
        if not config.supervisor_model:
            return (f"supervisor = {config.supervisor!r} needs supervisor_model: a YAML file whose plant and wind "
                    f"sections describe the kite (kite-fly --transport ros writes one)")
        try:
            _model(config.supervisor_model, models)
        except ConfigError as exc:
            return str(exc)
        from kite_sim.plant import CONTROL_LIMITS

        limit, unit = CONTROL_LIMITS["steering"]
        if config.steering_limit > limit:  # every choice would fail, counted only (a review)
            return (f"steering_limit = {config.steering_limit!r} is out of range for the supervisor: must be <= {limit} "
                    f"[{unit}] (its prediction model's steering, kite_sim.plant.CONTROL_LIMITS)")
    return None


def _model(path: str, models: dict | None):
    """The prediction model (plant, wind) of the file ``path``, from ``models`` if it was read
    before: a rebuild (parameter change, stream restart, activation) must not depend on the
    file still being there."""
    if models is not None and path in models:
        return models[path]
    from kite_sim.plant import KitePlant  # the model library, only when supervised
    from kite_sim.predictor import load_model

    model = load_model(path)
    try:  # a model the config accepts but the plant cannot build must be refused here, in one line
        KitePlant(model[0])
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(f"supervisor_model {path!r} cannot be flown: {exc}") from None
    if models is not None:
        models[path] = model
    return model


def _build(law: str, config: TrackingConfig, models: dict | None = None, planner=None):
    """The controller of ``config``: the law, under the supervisor with the model of
    ``supervisor_model`` when ``supervisor`` is on (docs/controller.md, deviation 17), its
    choices computed on ``planner`` (an executor; None: inside the answer to a sample)."""
    controller = make_controller(law, config)
    if supervised(config):
        from kite_sim.predictor import supervise

        controller = supervise(controller, *_model(config.supervisor_model, models), planner)
    return controller


# ---------------------------------------------------------------------------- the node
class ControllerNode(LifecycleNode):
    """The controller node (see the module docstring).

    Raises :class:`StartupError` from the constructor for an invalid start-up parameter.
    """

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        log = self.get_logger()
        # -- the law and its parameters (one source of truth: the config dataclass)
        name = self._declare("controller", "adaptive", str, _controller_descriptor(), None)
        try:
            self._config_cls = config_class(name)
        except ValueError:
            raise StartupError(f"controller = {name!r} is not allowed: must be one of "
                               + ", ".join(repr(c) for c in CONTROLLERS)) from None
        self._law = name
        autostart = self._declare("autostart", False, bool, ParameterDescriptor(
            name="autostart", type=ParameterType.PARAMETER_BOOL, read_only=True,
            description="configure and activate at start-up (false: wait for the lifecycle transitions on "
                        "~/change_state before answering any set)"), None)
        stamp_check = self._declare("stamp_check", True, bool, ParameterDescriptor(
            name="stamp_check", type=ParameterType.PARAMETER_BOOL, read_only=True,
            description="on a wall clock (use_sim_time false): drop measurement parts stamped more than "
                        "measurement_timeout behind this node's clock or one period ahead of it (a driver's clock "
                        "glitch, an unsynchronised clock, a part later than the watchdog allows); no effect in sim "
                        "time"), None)
        reliable_clock = self._declare("reliable_clock", False, bool, ParameterDescriptor(
            name="reliable_clock", type=ParameterType.PARAMETER_BOOL, read_only=True,
            description="sim time: read /clock reliable, as kite-plant's lockstep needs (kite-fly sets it; the plant "
                        "waits for every reliable reader to acknowledge an instant's /clock before it releases that "
                        "instant's sets); false: best effort, which matches every clock source (a bag player's too)"),
            None)
        self._fields: dict[str, type] = {}
        values = {}
        for pname, default, kind, desc in parameter_descriptors(self._config_cls):
            self._fields[pname] = kind
            values[pname] = self._declare(pname, default, kind, desc, self._config_cls)
        try:
            config = self._config_cls.from_dict(values)
        except ConfigError as exc:
            raise StartupError(str(exc)) from None
        self._models: dict = {}  # supervisor_model path -> (plant, wind), read once
        # the supervisor's choices with supervisor_delay > 0 are computed here, beside the data
        # path (one worker: one choice at a time); made on first use
        self._planner: ThreadPoolExecutor | None = None
        #: supervisor_model path -> the thread reading it ahead of the supervisor being switched on
        self._model_readers: dict[str, threading.Thread] = {}
        refusal = _node_refuses(config, self._models)
        if refusal:
            raise StartupError(refusal)
        # declared: ours (controller, autostart, stamp_check) and rclpy's (use_sim_time,
        # start_type_description_service), all in use; and the QoS overrides rclpy declares
        # for the measurement subscriptions when it makes them (below)
        ours = tuple(f"qos_overrides.{self.resolve_topic_name(t)}.subscription." for t in topics.MEASUREMENT_TOPICS)
        overrides = self._overrides()
        _check_qos_overrides(overrides, ours)
        ignored = sorted(p for p in set(overrides) - set(self._fields)
                         if not self.has_parameter(p) and not p.startswith(ours))
        foreign_qos = [p for p in ignored if p.startswith("qos_overrides.")]  # rclpy's convention, another topic
        ignored = [p for p in ignored if p not in foreign_qos]
        # a name no law has is a typo (steering_limt), not another law's setting: refused, as the
        # other nodes refuse an unknown parameter
        known = {f.name for law in CONTROLLERS for f in dataclasses.fields(config_class(law))}
        self._other_laws_fields = known - set(self._fields)
        unknown = [p for p in ignored if p not in known]
        if unknown:
            raise StartupError(f"unknown parameter{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}: no "
                               f"law ({', '.join(CONTROLLERS)}) has {'them' if len(unknown) > 1 else 'it'} "
                               "(kite-controller's parameters: docs/controller_node.md)")
        if ignored:
            log.warning(f"parameters not used by the {name} law, ignored: {', '.join(ignored)}")
        if foreign_qos:
            log.warning(f"QoS overrides ignored: {', '.join(foreign_qos)} (kite-controller takes them for its "
                        "measurement subscriptions only: qos_overrides.<topic>.subscription.reliability|depth|history)")
        self._read_model_ahead(config)

        # -- counters (cumulative; published on /diagnostics)
        self.counters = {
            "sets_completed": 0,  # complete sets from the synchroniser
            "sets_used": 0,  # given to the controller (answered with a command)
            "sets_held": 0,  # used, but the controller held its command (status != ok)
            "sets_rejected": 0,
            "sets_rejected_nonfinite": 0,
            "sets_rejected_quaternion": 0,
            "sets_rejected_undecodable": 0,  # a part whose stamp decoded but not the rest
            "stream_restarts": 0,  # stamps jumped back by more than measurement_timeout
            "stale_events": 0,  # transitions into ERROR (no usable set for measurement_timeout)
            "stale_commands": 0,  # steering messages published by the watchdog
            "stale_commands_stopped": 0,  # stale events whose commands stopped at stale_command_limit
            "output_guard": 0,  # non-finite / out-of-limit outputs replaced by the held command
            "callback_errors": 0,  # exceptions caught in callbacks (never fatal)
            "parameter_changes": 0,  # accepted runtime changes (each rebuilds the controller or moves the curve)
            "reference_moves": 0,  # of those, changes of reference_azimuth/_elevation alone (the law kept)
            "sets_ignored_inactive": 0,  # complete sets that arrived while the node was not active
            "parts_rejected_stamp": 0,  # wall clock, stamp_check: parts stamped too far behind or ahead of now
            "qos_incompatible": 0,  # publishers on a measurement topic whose QoS the subscription cannot match
            "activations": 0,  # lifecycle activations (each starts a fresh controller)
        }
        self._active = False
        self._lifecycle = "unconfigured"  # the managed-node state this node is in or going to
        # rclpy 7.1 (Jazzy) lets a transition that is not valid from the current state raise
        # out of the change_state service and kill the process (ros2/rclpy#1209): answer
        # success = false instead
        service = getattr(self, "_service_change_state", None)  # rclpy's private attribute (Jazzy)
        if service is not None:
            service.callback = self._safe_change_state(service.callback)
        self._reject_mark = 0  # sets_rejected at the last periodic diagnostics
        #: (the supervisor, its failed_plans, late_plans) at the last periodic diagnostics
        self._supervisor_mark: tuple = (None, 0, 0)
        self._command_ns_last = 0  # wall time from completing callback to steering published [ns]
        self._command_ns_max = 0
        self._last_command = 0.0  # last steering published (the held fallback)
        self._last_reference = None
        self._last_status = "no_data"
        self._last_stamp: int | None = None  # stamp of the last used set [ns]
        self._last_used_clock: int | None = None  # node-clock time it arrived [ns]
        self._last_used_steady: int | None = None  # steady-clock time it arrived (the wall-clock watchdog's) [ns]
        #: node-clock time of arrival minus stamp of the last 100 used sets [ns]: the part of
        #: the loop's dead time the stamps show (with synchronised clocks), for dead_time
        self._set_ages: collections.deque[int] = collections.deque(maxlen=100)
        #: stamps of the last 101 position parts received [ns]: the drivers' own rate, beside the
        #: ``rate`` parameter (parts, not sets: a lost or dropped set is not a slower sensor)
        self._part_stamps: collections.deque[int] = collections.deque(maxlen=101)
        self._rate_warned = False
        self._stale = False
        self._stale_over = False  # its stale commands have stopped at stale_command_limit
        self._stale_why = ""  # the kind of reason the last stale log line gave (_why_no_set)
        self._answered = False  # the current controller has answered at least one set
        self._level = None  # level of the last diagnostics published
        self._last_diag_clock: int | None = None

        # -- publishers and subscriptions (QoS from the contract table)
        self._pub_steering = self.create_publisher(
            Float64, topics.STEERING, qos.qos_profile(topics.STEERING))
        self._pub_reference = self.create_publisher(
            PointStamped, topics.REFERENCE, qos.qos_profile(topics.REFERENCE))
        self._pub_tracking = self.create_publisher(
            JointState, topics.TRACKING, qos.qos_profile(topics.TRACKING))
        self._pub_weights = self.create_publisher(
            JointState, topics.WEIGHTS, qos.qos_profile(topics.WEIGHTS))
        self._pub_diag = self.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, qos.qos_profile(topics.DIAGNOSTICS))
        self._pub_reference_path = self.create_publisher(
            Path, topics.REFERENCE_PATH, qos.qos_profile(topics.REFERENCE_PATH))
        self._announcer = CurveAnnouncer()  # when kite/controller/reference_path is (re)sent
        types = {topics.POSITION: PointStamped, topics.VELOCITY: Vector3Stamped,
                 topics.ACCELERATION: Vector3Stamped, topics.APPARENT_WIND: Vector3Stamped,
                 topics.ATTITUDE: QuaternionStamped}
        # raw: the parts are decoded from their CDR bytes (conversions.*_from_cdr, ~2 µs a part;
        # rclpy's deserialization into message objects costs 20 - 40 µs a part)
        self._types = types
        # qos_overrides.<topic>.subscription.reliability etc. (rclpy's convention): a hardware
        # driver that publishes best effort (sensor-data QoS) matches no reliable subscription;
        # a publisher that cannot match is counted and named on /diagnostics
        from rclpy.event_handler import SubscriptionEventCallbacks
        from rclpy.qos_overriding_options import QoSOverridingOptions

        self._subs = [self.create_subscription(
            types[t], t, partial(self._on_part, t), qos.qos_profile(t), raw=True,
            qos_overriding_options=QoSOverridingOptions.with_default_policies(),
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=partial(self._on_incompatible_qos, t)))
            for t in topics.MEASUREMENT_TOPICS]
        #: per measurement topic: the newest stamp, the frame id first seen (why no set completes,
        #: for /diagnostics; foreign frames are said once)
        self._newest_part_stamp: dict[str, int] = {}
        self._frames: dict[str, str] = {}
        #: each topic's (offset, bytes) that changes with its frame id: the id's CDR bytes (length
        #: and characters) at 12, or for a part that is not plain CDR its encapsulation at 0
        self._frame_raw: dict[str, tuple[int, bytes]] = {}
        self._frame_warned: dict[str, float] = {}  # topic -> when its frame was last warned of [s, monotonic]
        self._stamp_check = bool(stamp_check) and not self.get_parameter("use_sim_time").value
        self._stamp_reject: tuple[str, int] | None = None  # (topic, stamp - clock) of the last part dropped
        self._sync = StampSynchronizer(topics.MEASUREMENT_TOPICS)
        self._new_set_window()
        self._rejected_since_used = 0  # complete sets rejected since the last one used
        self._part_reject_mark = 0  # parts_rejected_stamp at the last periodic diagnostics
        self._qos_incompatible: dict[str, str] = {}  # topic -> the policy of its last mismatch
        self._wake_last = (self._subs[-1],)
        self._last_part_ns = 0  # wall time of the last measurement part taken [ns]
        self._timer = None
        # In sim time the watchdog runs at each /clock taken, before the sets of that instant
        # (kite_msgs_py.watchdog), not on the timer: kite-plant waits for the commands that
        # rule predicts, so runs through a gap are reproducible and equal the in-process loop.
        # The node's own reader of /clock is woken for and drained before every round of takes
        # (spin(), WaitLoop ``first``), so the instant a set is answered at is its release instant.
        self._lockstep: LockstepWatchdog | None = None
        self._clock_sub = None
        self._sim_clock_ns: int | None = None  # the newest /clock taken by _on_clock [ns]
        if self.get_parameter("use_sim_time").value:
            from rclpy.qos import QoSProfile, ReliabilityPolicy
            from rosgraph_msgs.msg import Clock

            # best effort, as rclpy's own /clock reader: it matches every clock source (kite-plant's
            # reliable one, and the best-effort ClockQoS of rclcpp tools such as a bag player).
            # reliable_clock (kite-plant's lockstep): reliable, so that the plant's wait for the
            # acknowledgement of each release instant's /clock includes this reader (docs/ros.md)
            reliability = ReliabilityPolicy.RELIABLE if reliable_clock else ReliabilityPolicy.BEST_EFFORT
            self._clock_sub = self.create_subscription(
                Clock, topics.CLOCK, self._on_clock, QoSProfile(depth=1, reliability=reliability), raw=True)
            self._wake_last = (*self._wake_last, self._clock_sub)
        self._apply(config)
        if autostart:
            for what, trigger in (("configure", self.trigger_configure), ("activate", self.trigger_activate)):
                if trigger() != TransitionCallbackReturn.SUCCESS:
                    raise StartupError(f"autostart: the {what} transition failed (see the log)")
            log.info(f"{name} controller ready: answering complete sets on {self.resolve_topic_name(topics.POSITION)} "
                     f"... (measurement_timeout {config.measurement_timeout} s, on_stale {config.on_stale})")
        else:
            log.info(f"{name} controller unconfigured (autostart false): send configure and activate on "
                     f"{self.get_fully_qualified_name()}/change_state to fly")

    # ------------------------------------------------------------------ lifecycle
    def _safe_change_state(self, handler):
        from rclpy.impl.implementation_singleton import rclpy_implementation

        def change_state(request, response):
            try:
                return handler(request, response)
            except rclpy_implementation.RCLError as exc:
                self.get_logger().warning(f"lifecycle transition {request.transition.id} "
                                          f"{request.transition.label!r} refused in state {self._lifecycle}: {exc}")
                response.success = False
                return response
        return change_state

    def _transition(self, target: str, active: bool, what: str, state, base=None) -> TransitionCallbackReturn:
        """Enter ``target``; rclpy swallows a callback's exception silently, so log it here
        and leave the node not commanding."""
        try:
            if active:
                self._fresh_start()
            self._active = active
            self._stale = self._stale_over = False
            self._lifecycle = target
            if active:
                self.counters["activations"] += 1
            self.get_logger().info(what)
            self._maybe_publish_diagnostics(force=True)
            return base(state) if base is not None else TransitionCallbackReturn.SUCCESS
        except Exception as exc:  # noqa: BLE001
            self._active = False
            self.get_logger().error(f"lifecycle transition to {target} failed: {exc!r}")
            return TransitionCallbackReturn.ERROR

    def _fresh_start(self) -> None:
        """A fresh controller, synchroniser, watchdog and report: the kite may be anywhere
        after a hand-over."""
        self._sync.reset()
        self._apply(self._config)
        self._last_command = 0.0
        self._last_reference = None
        self._last_status = "no_data"
        self._last_stamp = None
        self._last_used_clock = None
        self._last_used_steady = None
        self._level = None
        self._last_diag_clock = None
        self._reject_mark = self.counters["sets_rejected"]
        self._part_reject_mark = self.counters["parts_rejected_stamp"]
        self._new_set_window()
        self._rejected_since_used = 0
        self._stamp_reject = None

    def on_configure(self, state) -> TransitionCallbackReturn:
        # the parameters were validated at start-up and on every change: nothing else to set up
        return self._transition("inactive", False, "configured (inactive): activate to fly", state)

    def on_activate(self, state) -> TransitionCallbackReturn:
        return self._transition("active", True, "activated: answering measurement sets", state,
                                super().on_activate)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        return self._transition("inactive", False, "deactivated: no more commands", state, super().on_deactivate)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        return self._transition("unconfigured", False, "cleaned up (unconfigured)", state)

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        return self._transition("finalized", False, "shut down (finalized): restart the node to fly", state)

    def on_error(self, state) -> TransitionCallbackReturn:
        return self._transition("unconfigured", False, "lifecycle error: back to unconfigured", state)

    # ------------------------------------------------------------------ parameters
    def _overrides(self) -> dict[str, Any]:
        # rclpy keeps the --ros-args / params-file values here; read-only use, for the
        # messages about wrong types and unused parameters.
        return {k: p.value for k, p in getattr(self, "_parameter_overrides", {}).items()}

    def _declare(self, name: str, default: Any, kind: type, desc: ParameterDescriptor,
                 cls: type[TrackingConfig] | None) -> Any:
        """Declare one parameter; wrong types and out-of-range values become StartupError
        with the config's text. An integer given for a float parameter is accepted."""
        try:
            return self.declare_parameter(name, default, _copy(desc)).value
        except InvalidParameterTypeException:
            value = self._overrides().get(name)
            if not (kind is float and isinstance(value, int) and not isinstance(value, bool)):
                choices = _choices(cls, name)
                hint = (f" (one of {', '.join(repr(c) for c in choices)}; a YAML word such as off or on is read as "
                        "true or false unless quoted)" if kind is str and choices else "")
                raise StartupError(f"parameter {name} = {value!r} has the wrong type: "
                                   f"expected {_TYPE_TEXT[kind]}{hint}") from None
            try:
                return self.declare_parameter(name, float(value), _copy(desc), ignore_override=True).value
            except InvalidParameterValueException as exc:
                # an integer outside the descriptor's range: before, this escaped as a traceback
                raise _invalid_value(name, float(value), cls, exc) from None
        except InvalidParameterValueException as exc:
            raise _invalid_value(name, self._overrides().get(name), cls, exc) from None

    def _read_model_ahead(self, config: TrackingConfig) -> None:
        """With ``supervisor_model`` set and the supervisor off, read and build the model on a
        thread of its own now, so that switching the supervisor on in flight does not stop the
        loop for the ~1.5 s the model library takes to load on first use (the watchdog would
        act meanwhile). A model that cannot be flown is refused, with its reason, when the
        supervisor is switched on; here its error is dropped."""
        path = getattr(config, "supervisor_model", "")  # the PI law has none
        if not path or supervised(config) or path in self._models or path in self._model_readers:
            return

        def read() -> None:
            try:
                _model(path, self._models)
            except Exception:  # noqa: BLE001 - said when the supervisor is switched on
                self._model_readers.pop(path, None)  # a fixed file at this path is read ahead again

        reader = self._model_readers[path] = threading.Thread(target=read, name="supervisor-model", daemon=True)
        reader.start()

    def _coerce(self, p: Parameter) -> Parameter:
        """An integer for a float parameter, and an integral double (21.0) for an integer one,
        as the config machinery takes them (rclpy's typed parameters would refuse the latter
        naming no parameter)."""
        if (self._fields.get(p.name) is float and p.type_ == Parameter.Type.INTEGER):
            return Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
        if (self._fields.get(p.name) is int and p.type_ == Parameter.Type.DOUBLE and math.isfinite(p.value)
                and float(p.value).is_integer()):
            return Parameter(p.name, Parameter.Type.INTEGER, int(p.value))
        return p

    def set_parameters(self, parameter_list: Sequence[Parameter]) -> list[SetParametersResult]:
        """As rclpy's, one parameter at a time, through :meth:`set_parameters_atomically`."""
        return [self.set_parameters_atomically([p]) for p in parameter_list]

    def set_parameters_atomically(self, parameter_list: Sequence[Parameter]) -> SetParametersResult:
        """Validate with the config machinery first (refusal reason = the ConfigError's
        one line), then let rclpy check types/descriptors and store. An accepted change of
        the reference's place or slew (``MOVE_FIELDS``) or of ``on_stale`` or
        ``stale_command_limit``, alone
        (``RETARGET_FIELDS``), is handed to the flying law (``retarget``: a move of the curve,
        or the watchdog's policy); any other change of a config field rebuilds the
        controller (a reset that keeps the command in effect, the measured set ages and the
        curve being flown, which moves on to its configured place; see the docs)."""
        params = [self._coerce(p) for p in parameter_list]
        undeclared = [p.name for p in params if not self.has_parameter(p.name)]
        if undeclared:  # rclpy's own reason names none of them
            other = [n for n in undeclared if n in self._other_laws_fields]
            why = (f"{', '.join(other)}: not a parameter of the {self._law} law (the law is chosen at start-up: "
                   "controller)" if other == undeclared else
                   f"undeclared parameter{'s' if len(undeclared) > 1 else ''} {', '.join(undeclared)} "
                   "(kite-controller's parameters: docs/controller_node.md)")
            return SetParametersResult(successful=False, reason=why)
        for p in params:
            if p.name == "use_sim_time" and bool(p.value) != bool(self.get_parameter("use_sim_time").value):
                return SetParametersResult(successful=False, reason=(
                    "use_sim_time is fixed at start-up (the watchdog runs on /clock or on a timer by it): "
                    "restart the node to change it"))
        changes = {p.name: p.value for p in params if p.name in self._fields}
        candidate = built = move = None
        store_only = False
        if changes:
            try:
                candidate = self._config.replace(**changes)
                reader = self._model_readers.get(candidate.supervisor_model) if supervised(candidate) else None
                if reader is not None:  # being read ahead: wait for it rather than read it twice
                    reader.join()
                refusal = _node_refuses(candidate, self._models)
                if refusal:
                    return SetParametersResult(successful=False, reason=refusal)
                moved = {k for k in changes if getattr(candidate, k) != getattr(self._config, k)}
                if moved and moved <= RETARGET_FIELDS:  # the curve's place or slew (§6.2), on_stale: the law flies on
                    move = moved
                elif moved == {"supervisor_model"} and not supervised(candidate):
                    # the law without its supervisor does not read it: stored and read ahead, no
                    # rebuild (it had reset the law's learnt weights); a file that is not there or
                    # not YAML is refused now, a model that cannot be flown when it is switched on
                    if candidate.supervisor_model:
                        from kite_msgs_py.config import load_yaml

                        try:
                            load_yaml(candidate.supervisor_model)
                        except ConfigError as exc:
                            raise ConfigError(f"supervisor_model: {exc}") from None
                    store_only = True
                elif candidate != self._config:  # build before storing: a refused value stores nothing
                    built = _build(self._law, candidate, self._models, self._planner_for(candidate))
            except (ConfigError, TypeError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            except Exception as exc:  # noqa: BLE001 - a value the law cannot use must not kill the node
                return SetParametersResult(successful=False, reason=f"controller cannot be built: {exc}")
        result = super().set_parameters_atomically(params)
        if result.successful and candidate is not None:
            self._read_model_ahead(candidate)
        if result.successful and move is not None:
            self.counters["parameter_changes"] += 1
            try:
                self._controller.retarget(candidate)
            except Exception as exc:  # noqa: BLE001 - a stored value the law refuses must not kill the node
                self.get_logger().error(f"parameters {', '.join(sorted(move))}: the flying law refused them ({exc}); "
                                        "controller rebuilt (state reset; the command in effect kept)")
                self._apply(candidate, _build(self._law, candidate, self._models, self._planner_for(candidate)),
                            carry=True)
                return result
            if "reference_moves" in move:  # a new plan: its T counts from the next set
                self._schedule = ReferenceSchedule(candidate.reference_moves)
            self._config = candidate
            self._lockstep.limit_ns = ns_from_seconds(candidate.stale_command_limit)  # (the wall clock's too)
            if move & {"reference_azimuth", "reference_elevation"}:
                self.counters["reference_moves"] += 1
                how = (f"at {candidate.reference_slew_rate:g} rad/s" if candidate.reference_slew_rate > 0.0
                       else "at once (reference_slew_rate 0), re-acquired")
                self.get_logger().info(f"reference moving to azimuth {candidate.reference_azimuth:.4f} rad, elevation "
                                       f"{candidate.reference_elevation:.4f} rad {how}; the law's state kept")
            else:
                self.get_logger().info(f"parameters {', '.join(sorted(move))} changed; the law's state kept")
            if move & MOVE_FIELDS:  # (on_stale alone leaves the curve where it is)
                self._announcer.new_period()  # the next answer sends the moving curve
                if not self._controller.reference_moving:
                    self._publish_reference_path()  # moved at once (slew rate 0, or no flight yet)
        elif result.successful and store_only:
            self.counters["parameter_changes"] += 1
            self._config = candidate
            law = self._controller
            if getattr(law, "config", None) is not None and hasattr(law.config, "supervisor_model"):
                law.config = law.config.replace(supervisor_model=candidate.supervisor_model)  # (retarget compares)
            self.get_logger().info(f"supervisor_model set to {candidate.supervisor_model!r} (read ahead; the "
                                   "supervisor is off); the law's state kept")
        elif result.successful and built is not None:
            self.counters["parameter_changes"] += 1
            self.get_logger().info(f"parameters {', '.join(sorted(changes))} changed: controller rebuilt "
                                   "(state reset; the command in effect kept)")
            self._apply(candidate, built, carry=True)
        return result

    def _apply(self, config: TrackingConfig, controller=None, carry: bool = False, flight: bool = True) -> None:
        """(Re)build the controller from a validated config: a reset of its state. With
        ``carry`` (a parameter change in flight) the new law continues from the last published
        command, within the rate limit, and from the stream's set ages (measured dead time),
        and the watchdog keeps acting on it. A new start (not ``carry``) starts the
        ``reference_moves`` schedule afresh; a change of it starts the new one. ``flight``
        False: the commands in flight are not handed over (stamps that stepped back: the old
        law's are stamped on the old clock)."""
        if not carry or config.reference_moves != self._config.reference_moves:
            self._schedule = ReferenceSchedule(config.reference_moves)
        self._config = config
        old = getattr(self, "_controller", None)
        if isinstance(old, ModelPredictiveSupervisor):  # its choice being made must not hold up the worker
            old.cancel()
        self._controller = (controller if controller is not None
                            else _build(self._law, config, self._models, self._planner_for(config)))
        if carry:
            # the kite flies on under the last command: the new law moves from it within the
            # rate limit (the actuator's), not in one step to neutral
            self._controller.continue_from(self._last_command)
            self._controller.restore_set_ages(self._set_ages)
            # under a dead time the old law's latest commands have not acted yet: the new one
            # predicts from them (the PI law has no dead time, hence no such methods)
            in_flight = getattr(old, "commands_in_flight", None) if flight else None
            take = getattr(self._controller, "continue_flight", None)
            if in_flight is not None and take is not None and self._last_stamp is not None:
                take(*in_flight(self._last_stamp))
            # a curve part-way through a move (or moved through the kite) moves on, not jumps
            if old is not None and self._last_stamp is not None:
                self._controller.continue_reference(old.reference)
        else:  # a new start (activation, a new stream): its latency is measured afresh
            self._answered = self._stale_over = False
            self._set_ages.clear()
        if isinstance(self._controller, ModelPredictiveSupervisor):
            # in sim-time lockstep a sample waits for a late choice (the bags stay deterministic),
            # up to a backstop against a hung worker; on a wall clock it never does: the choice
            # is dropped and counted
            sim_time = self.get_parameter("use_sim_time").value
            self._controller.wait_limit_s = SIM_TIME_PLAN_WAIT_S if sim_time else 0.0
            if not sim_time and config.supervisor_delay == 0.0:  # allowed (a bench test), but said (a review)
                self.get_logger().warning(
                    "supervisor_delay = 0 on the wall clock: every choice is computed inside the answer to its set, "
                    "which waits 0.1-0.3 s for it every supervisor_period (and the watchdog with it); set "
                    "supervisor_delay >= 0.1 to compute the choices beside the data path")
        self._announcer.new_period()
        self._publish_reference_path()
        self._timeout_ns = ns_from_seconds(config.measurement_timeout)
        #: stamp_check: how far ahead of the node's clock a stamp may be (clock sync error) [ns]
        self._lead_ns = max(min(self._timeout_ns, ns_from_seconds(1.0 / config.rate)), _MIN_LEAD_NS)
        if config.rate != getattr(self, "_warned_rate", config.rate):
            self._rate_warned = False  # a new rate: compared afresh
        self._sync.horizon_ns = self._timeout_ns
        # room for every stamp within the horizon (a fixed 64 was 0.32 s at 200 Hz, and a part
        # lagging more than that dropped every set; a review), also of a part published faster
        # than the others (sync.pending_capacity)
        self._sync.max_pending = pending_capacity(config.measurement_timeout, config.rate)
        period = watchdog_period_s(config.rate, config.measurement_timeout)
        lockstep = LockstepWatchdog.for_controller(config)
        if carry and self._lockstep is not None:  # the same flight: its gap and last command go on
            lockstep.last_used_ns, lockstep.next_ns = self._lockstep.last_used_ns, self._lockstep.next_ns
        self._lockstep = lockstep
        if self._clock_sub is None and (self._timer is None or abs(self._timer.timer_period_ns - period * 1e9) > 1):
            # (a wall clock only: in sim time the watchdog and the diagnostics run on /clock)
            if self._timer is not None:
                self.destroy_timer(self._timer)
            # on the steady clock: a timer on the node's clock (the system time) stopped for as
            # long as an NTP or chrony step put the clock back, and no stale command, ERROR or
            # diagnostics went out meanwhile (a review); the ticks read the node's clock still
            self._timer = self.create_timer(period, self._on_tick, clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def _publish_reference_path(self, stamp: int | None = None) -> None:
        """Send the curve the controller now tracks on ``kite/controller/reference_path``
        (latched), when it is not the one sent last: at start-up, after a parameter change
        that moves it, and after every answer (``stamp``: the set's) that found it moved — a
        reference move, or an acquisition far from the curve, which moves it through the kite —
        at most once per second of stamps while it moves, and when it arrives."""
        if not self._announcer.due(self._controller, stamp):
            return
        points, tangents = self._controller.reference.sample_with_tangents(topics.REFERENCE_PATH_POINTS)
        header = self.get_clock().now().nanoseconds if stamp is None else stamp
        self._pub_reference_path.publish(conversions.cdr_reference_path(header, points, tangents))

    def _planner_for(self, config: TrackingConfig) -> ThreadPoolExecutor | None:
        """The background worker of a supervisor whose choices take effect later
        (``supervisor_delay`` > 0); None where a choice is computed inside the answer."""
        if not (supervised(config) and config.supervisor_delay > 0.0):
            return None
        if self._planner is None:
            self._planner = ThreadPoolExecutor(max_workers=1, thread_name_prefix="supervisor")
            # the worker holds the GIL for CPython's switch interval (5 ms) at a time: a set
            # arriving meanwhile would wait that long for each of the data path's GIL takes
            if _PLANNERS[0] == 0:
                _PLANNERS[1] = sys.getswitchinterval()
                sys.setswitchinterval(min(_PLANNERS[1], PLANNER_SWITCH_INTERVAL_S))
            _PLANNERS[0] += 1
        return self._planner

    def destroy_node(self) -> None:
        if getattr(self, "_planner", None) is not None:  # a choice being computed is dropped, not waited for
            self._planner.shutdown(wait=False, cancel_futures=True)
            self._planner = None
            _PLANNERS[0] -= 1
            if _PLANNERS[0] == 0:
                sys.setswitchinterval(_PLANNERS[1])
        super().destroy_node()

    @property
    def config(self) -> TrackingConfig:
        return self._config

    @property
    def controller(self):
        return self._controller

    # ------------------------------------------------------------------ data path
    def wake_subscriptions(self):
        """The subscriptions worth waking up for (None: all), asked before every wait.

        No set can complete before its last part arrives, so while data flow and no partial
        set is pending, the node waits only for the last topic of the contract's order (the
        order publishers send a set in): when it wakes, the other four parts and ``/clock``
        are normally in already and are taken in the same wake-up — one wake-up per set
        instead of one per part. A partial set pending (parts in another order, a lost part)
        or no data for ``_IDLE_NS``: wait for everything, as without this.
        """
        if self._sync.pending or time.monotonic_ns() - self._last_part_ns > _IDLE_NS:
            return None
        return self._wake_last

    def first_subscriptions(self) -> tuple:
        """The subscriptions to drain before any other at each wake-up: in sim time the node's
        own ``/clock`` reader, so the watchdog runs at each instant before that instant's sets
        and a set is answered at the newest time (kite_msgs_py.watchdog)."""
        return (self._clock_sub,) if self._clock_sub is not None else ()

    def _on_part(self, topic: str, data: bytes) -> None:
        t0 = time.perf_counter_ns()
        self._last_part_ns = time.monotonic_ns()
        try:
            try:
                stamp = conversions.stamp_from_cdr(data)
            except ValueError:  # not plain CDR: let rclpy decode it
                stamp = conversions.stamp_ns(deserialize_message(data, self._types[topic]))
            mark = self._frame_raw.get(topic)  # (offset, bytes) as last checked: a compare a part
            if mark is None or data[mark[0]:mark[0] + len(mark[1])] != mark[1]:
                self._check_frame(topic, data)
            if self._stamp_check and not self._stamp_plausible(topic, stamp):
                return
            if topic == topics.POSITION:
                if self._part_stamps and stamp <= self._part_stamps[-1]:
                    self._part_stamps.clear()  # a new stream (or a repeat)
                self._part_stamps.append(stamp)
            self._qos_incompatible.pop(topic, None)  # something does arrive on it
            sc = self._sync.counters
            ignored = sc.late + sc.duplicates
            done = self._sync.add(topic, stamp, data)
            if sc.late + sc.duplicates > ignored:  # behind the last set, or a repeat: not towards a set
                self._ignored_since_set += 1
            else:
                self._parts_since_set[topic] += 1
                self._newest_part_stamp[topic] = stamp
            if done is not None:
                self._new_set_window()
                self._on_set(done.stamp_ns, done.values, t0, done.restart)
        except Exception as exc:  # never die on a bad message
            if not self.context.ok():
                return
            self.counters["callback_errors"] += 1
            self.get_logger().error(f"callback error on {topic}: {exc!r}", throttle_duration_sec=1.0)

    def _new_set_window(self) -> None:
        """Start counting afresh what arrives towards the next complete set (_why_no_set)."""
        self._parts_since_set = dict.fromkeys(topics.MEASUREMENT_TOPICS, 0)  # parts taken, per topic
        self._stamp_rejects_since_set = 0  # parts dropped by stamp_check
        self._ignored_since_set = 0  # late or repeated parts
        self._conflict_mark = self._sync.counters.conflicts  # parts repeating a stamp with other bytes

    def _stamp_plausible(self, topic: str, stamp: int) -> bool:
        """On a wall clock (``stamp_check``): whether a part's stamp lies at most
        measurement_timeout behind the node's clock and at most one period (1/rate, or
        measurement_timeout if shorter) ahead of it. One outside cannot be flown on. Ahead, it
        is a clock glitch or an unsynchronised driver clock: answered, it would be taken for
        a set after a gap of that length (the steering moving by the gap's worth of rate limit
        at once) and the true sets after it for late ones. Behind, it is older than the
        watchdog allows. Dropped before the synchroniser, so it moves nothing."""
        offset = stamp - time.time_ns()  # the node's clock on a wall clock (6 µs less than get_clock().now())
        if -self._timeout_ns <= offset <= self._lead_ns:
            return True
        self.counters["parts_rejected_stamp"] += 1
        self._stamp_rejects_since_set += 1
        self._stamp_reject = (topic, offset)
        self.get_logger().warning(
            f"{topic} part stamped {offset * 1e-9:+.3f} s from this node's clock dropped: {_STAMP_RULE}",
            throttle_duration_sec=1.0)
        if self.counters["parts_rejected_stamp"] - self._part_reject_mark == 1:
            self._maybe_publish_diagnostics(force=True)  # the first of a reporting period at once
        return False

    def _check_frame(self, topic: str, data: bytes) -> None:
        """A part whose frame id is not the one last seen on its topic (the first part; a driver
        restarted in another frame: it had been checked once per process, a review): a frame id
        other than the contract's is said once per change (the values are flown as ground-frame
        values; there is no transform to apply)."""
        try:
            try:
                frame = conversions.frame_from_cdr(data)
                size = int.from_bytes(data[12:16], "little" if data[1] == 1 else "big")
                self._frame_raw[topic] = (12, bytes(data[12:16 + size]))
            except ValueError:  # not plain CDR: let rclpy decode it, again only when the encoding changes
                frame = deserialize_message(data, self._types[topic]).header.frame_id
                self._frame_raw[topic] = (0, bytes(data[:4]))
        except Exception:  # noqa: BLE001 - a truncated part: the set it completes is rejected as undecodable
            return
        if len(frame) > 64:  # a driver's garbage must not fill every log line and diagnostics message
            frame = frame[:61] + "..."
        before = self._frames.get(topic)
        self._frames[topic] = frame
        now = time.monotonic()
        if frame != before and frame != topics.FRAME_GROUND and now - self._frame_warned.get(topic, -2.0) >= 1.0:
            # at most once a second per topic (two publishers in two frames alternate at the part
            # rate; rclpy's throttle is per line, and had dropped the other topics' warnings)
            self._frame_warned[topic] = now
            self.get_logger().warning(
                f"{topic} is in frame {frame!r}, not {topics.FRAME_GROUND!r}: flown as ground-frame values "
                "(x downwind, z up, origin at the tether's ground attachment; docs/interface.md)")

    def _on_incompatible_qos(self, topic: str, info) -> None:
        """A publisher on ``topic`` offers a QoS this subscription cannot match: counted (each
        mismatch event), logged once per topic, named on /diagnostics until a part arrives."""
        try:
            self.counters["qos_incompatible"] += max(int(info.total_count_change), 0)
            kind = getattr(info.last_policy_kind, "name", str(info.last_policy_kind)).removeprefix("RMW_QOS_POLICY_")
            if topic not in self._qos_incompatible:  # rclpy logs it only when no callback is given
                self.get_logger().warning(
                    f"a publisher on {self.resolve_topic_name(topic)} offers a QoS this subscription cannot match "
                    f"({kind}): nothing it sends arrives ({_qos_fix(self.resolve_topic_name(topic), kind)})")
            self._qos_incompatible[topic] = kind
            self._maybe_publish_diagnostics(force=True)
        except Exception as exc:  # never die on an event
            self.counters["callback_errors"] += 1
            self.get_logger().error(f"QoS event error on {topic}: {exc!r}", throttle_duration_sec=1.0)

    def _arrival_ns(self) -> int | None:
        """When a set arrived, now [ns] (None: sim time not started): in sim time the /clock
        this node took last, which the lockstep makes the set's release instant (0 included);
        on a wall clock, or in sim time before this node's reader took a /clock, its clock."""
        now = self._sim_clock_ns if self._clock_sub is not None else None
        if now is None:
            now = self.get_clock().now().nanoseconds or None
        return now

    def _valid_set(self, stamp: int, parts: dict) -> MeasurementSet | None:
        """The set decoded, or None when it is rejected (counted in ``sets_rejected`` and its
        reason's counter, and logged)."""
        c = self.counters
        try:
            m = self._decode(parts)
        except Exception as exc:  # noqa: BLE001 - e.g. a truncated part that only its stamp survived
            kind, why = "undecodable", f"undecodable part: {exc!r}"
        else:
            if m.is_finite() and quaternion_is_unit(m.attitude):
                return m
            kind, why = ("nonfinite", "non-finite value") if not m.is_finite() else \
                ("quaternion", "non-unit attitude quaternion")
        c["sets_rejected"] += 1
        c[f"sets_rejected_{kind}"] += 1
        self._rejected(stamp, why)
        return None

    def _decode(self, parts: dict):
        try:
            return conversions.measurement_from_cdr(parts)
        except ValueError:  # not plain CDR (another vendor's encoding): let rclpy decode it
            return conversions.measurement_from_msgs(
                {t: deserialize_message(data, self._types[t]) for t, data in parts.items()})

    def _on_set(self, stamp: int, parts: dict, t0: int, restart: bool = False) -> None:
        c = self.counters
        c["sets_completed"] += 1
        if not self._active:  # unconfigured or inactive: someone else flies the kite
            c["sets_ignored_inactive"] += 1
            # validated all the same, so that a pre-flight check (kite-operator check) sees an
            # INS publishing NaN before it is flown (a review: it passed, and every set was
            # rejected once active)
            if self._valid_set(stamp, parts) is not None:
                # their age on arrival too, for the check's clock-offset WARN (set_age_ms_*): an
                # activation starts the law's from none (a review: it had been "" before any flight)
                if (now := self._arrival_ns()) is not None:
                    self._set_ages.append(now - stamp)
            return
        if restart:  # stamps jumped back by more than measurement_timeout: a new stream
            c["stream_restarts"] += 1
            if self._stamp_check and self._answered:
                # parts that pass the stamp check are stamped near this node's clock: stamps that
                # jumped back are that clock stepped back (chrony, PTP), not a new flight. The kite
                # flies on: the law is rebuilt for the new stamps but continues from the command
                # in effect (a full reset had stepped it to neutral; a review)
                self.get_logger().warning(f"measurement stamps stepped back to {stamp} ns with this node's clock: "
                                          "controller rebuilt on the new stamps, the command in effect kept")
                if self._last_stamp is not None:  # the plan of moves goes on from where it was (not again
                    # from its first entry: a review), this set one period after the last
                    self._schedule.shift(stamp - self._last_stamp - ns_from_seconds(1.0 / self._config.rate))
                self._apply(self._config, carry=True, flight=False)
            else:
                self.get_logger().warning(f"measurement stamps restarted at {stamp} ns: controller rebuilt (full reset)")
                self._apply(self._config)
        m = self._valid_set(stamp, parts)
        if m is None:
            return
        target = self._schedule.due(stamp)  # reference_moves, over the sets answered, before the answer
        if target is not None:
            self._scheduled_move(stamp, *target)
        now = self._arrival_ns()
        age = now - stamp if now is not None else None
        try:
            if age is not None:
                self._controller.observe_set_age(age)
            out = self._controller.update(m)
        except Exception as exc:  # a library bug must not cost the answer: hold the command
            c["callback_errors"] += 1
            self.get_logger().error(f"controller.update failed at {stamp} ns: {exc!r}", throttle_duration_sec=1.0)
            out = None
        u = self._publish_steering(out.steering if out is not None else None)
        self._command_ns_last = dt = time.perf_counter_ns() - t0
        if dt > self._command_ns_max:
            self._command_ns_max = dt
        ref = out.reference if out is not None else None
        if ref is None or not all(math.isfinite(x) for x in ref):
            if out is not None:  # a controller that raised is counted once, in callback_errors
                c["output_guard"] += 1
            ref = self._last_reference if self._last_reference is not None else (0.0, 0.0, 1.0)
        self._last_reference = ref
        # pre-serialized CDR (the same bytes rclpy would serialize; no message objects)
        self._pub_reference.publish(conversions.cdr_point_stamped(stamp, ref))
        if out is None:
            # the answer is held; its telemetry says so (and --cycles' plant, waiting for it, goes on)
            held = {**_ERROR_TELEMETRY, "set_age": set_age_value(age)}
            self._pub_tracking.publish(conversions.cdr_tracking(stamp, held))
        else:
            self._pub_tracking.publish(conversions.cdr_tracking(stamp, out.tracking_values(age)))
            if out.weights is not None:
                w = out.weights
                self._pub_weights.publish(conversions.cdr_weights(stamp, w[0], w[1], w[2]))
        c["sets_used"] += 1
        status = out.status if out is not None else "controller_error"
        if status != OK:
            c["sets_held"] += 1
        self._last_status = status
        self._last_stamp = stamp
        self._last_used_clock = now  # None: sim time not started, let the watchdog start it
        self._last_used_steady = time.monotonic_ns()
        if now is not None:
            self._lockstep.used(now)
            self._set_ages.append(age)
        self._answered = True
        self._rejected_since_used = 0
        self._stale_over = False
        if self._stale:
            self._stale = False
            self.get_logger().info(f"measurement sets are back (stamp {stamp} ns): tracking resumed")
        self._last_command = u
        self._publish_reference_path(stamp)  # the curve moves (move_reference, or an acquisition far from it)
        self._maybe_publish_diagnostics()

    def _scheduled_move(self, stamp: int, azimuth: float, elevation: float) -> None:
        """A move of ``reference_moves`` fell due at this set: set the node's own parameters,
        so they, the diagnostics and any rebuild follow it, as an operator's change would."""
        result = self.set_parameters_atomically([Parameter("reference_azimuth", Parameter.Type.DOUBLE, azimuth),
                                                 Parameter("reference_elevation", Parameter.Type.DOUBLE, elevation)])
        if not result.successful:  # validated with the schedule; kept for safety, never fatal
            self.get_logger().error(f"scheduled reference move at {stamp} ns refused: {result.reason}")

    def _publish_steering(self, u: float | None) -> float:
        """Publish u if finite and within the limit, else the held command (None: the controller
        raised, counted in callback_errors). The held command is the last one published, within
        the limit as it is now: a ``steering_limit`` lowered since must not be exceeded by it."""
        if u is None or not (math.isfinite(u) and abs(u) <= self._config.steering_limit):
            if u is not None:
                self.counters["output_guard"] += 1
            limit = self._config.steering_limit
            u = max(-limit, min(limit, self._last_command))
        self._pub_steering.publish(conversions.cdr_float64(u))
        self._last_command = u
        return u

    def _rejected(self, stamp: int, why: str) -> None:
        self._rejected_since_used += 1
        self.get_logger().warning(f"measurement set {stamp} ns rejected: {why}", throttle_duration_sec=1.0)
        # the first of a reporting period at once (the level changes with it), the rest with the
        # periodic report: an INS publishing NaN while it aligns, at 200 Hz, had flooded
        # /diagnostics at 200 Hz (a review)
        if self.counters["sets_rejected"] - self._reject_mark == 1:
            self._maybe_publish_diagnostics(force=True)

    # ------------------------------------------------------------------ watchdog, diagnostics
    def _on_tick(self) -> None:
        """The timer, on a wall clock: the watchdog and the periodic diagnostics (in sim time
        both run at each /clock instead: _on_clock)."""
        if not self.context.ok() or self._clock_sub is not None:  # shutting down; or sim time
            return
        try:
            self._tick(self.get_clock().now().nanoseconds)
        except Exception as exc:
            if not self.context.ok():
                return
            self.counters["callback_errors"] += 1
            self.get_logger().error(f"watchdog error: {exc!r}", throttle_duration_sec=1.0)

    def _tick(self, now: int, lockstep: LockstepWatchdog | None = None) -> None:
        if self._last_diag_clock is not None and now < self._last_diag_clock:
            self._last_diag_clock = None  # keep the periodic diagnostics going after a jump back
        if self._active:  # not active: no watchdog (nothing is commanded), the periodic report only
            self._watchdog(now, lockstep)
        periodic = self._last_diag_clock is None or now - self._last_diag_clock >= DIAGNOSTICS_PERIOD_S * 1e9
        self._maybe_publish_diagnostics(force=periodic, periodic=periodic, now=now)

    def _on_clock(self, data: bytes) -> None:
        """Sim time: the watchdog at this instant, before its sets (kite_msgs_py.watchdog), and
        the diagnostics (periodic, and at once on a change of level), stamped with the instant."""
        try:
            now = conversions.clock_from_cdr(data)
            if now < 0:  # no sim starts before 0 (rclpy's own time source refuses it too)
                self.counters["callback_errors"] += 1
                self.get_logger().error(f"/clock of {now} ns ignored: negative", throttle_duration_sec=1.0)
                return
            if self._sim_clock_ns is not None and now < self._sim_clock_ns:  # the sim restarted
                self._lockstep.rewind(now)
                self._stale_over = False  # (the wait starts again at the new time)
            self._sim_clock_ns = now
            self._tick(now, self._lockstep)  # a /clock of 0 is a time too: the sim's start, the wait starts there
        except Exception as exc:  # never die on a bad message
            if not self.context.ok():
                return
            self.counters["callback_errors"] += 1
            self.get_logger().error(f"watchdog error on /clock: {exc!r}", throttle_duration_sec=1.0)

    def _watchdog(self, now: int, lockstep: LockstepWatchdog | None = None) -> None:
        """No usable set for measurement_timeout: ERROR once, and on_stale's command (on a
        timer: at every tick; in sim time: when ``lockstep`` says it is due)."""
        age = self._waited_ns(now)
        if age > self._timeout_ns:
            why = self._why_no_set()[0]
            if not self._stale:
                self._stale = True
                self.counters["stale_events"] += 1
                self.get_logger().error(self._stale_message(age), throttle_duration_sec=1.0)
            elif why != self._stale_why:  # the log says it again when the reason changes
                self.get_logger().error(self._stale_message(age), throttle_duration_sec=1.0)
            self._stale_why = why
            # (once stopped, stopped until a set comes: a limit raised meanwhile does not start
            # the held commands again, which would take the kite back from a fallback flying it)
            over = self._stale_over or (self._answered and stale_commands_over(age, self._timeout_ns,
                                                                               self._lockstep.limit_ns))
            if over and not self._stale_over:
                self._stale_over = True
                self.counters["stale_commands_stopped"] += 1
                self.get_logger().error(self._stale_message(age), throttle_duration_sec=1.0)
            if self._answered and not over and (lockstep is None or lockstep.due(now)):
                out = self._controller.stale(self._last_stamp + age)
                self._last_status = out.status
                self.counters["stale_commands"] += 1
                if lockstep is not None:  # the diagnostics first: the command lets the lockstep go on
                    self._maybe_publish_diagnostics(now=now)
                self._publish_steering(out.steering)

    def _waited_ns(self, now: int, begin: bool = True) -> int:
        """How long the node has waited for a usable set [ns], since the last one or since the
        wait began (its first look): in sim time on /clock (``now``; a step back, a sim
        restarted, starts the wait over); on a wall clock on the steady clock, so that a step
        of the system clock (NTP, chrony) neither restarts the wait (back: a stale node had said
        "no usable measurement set for 0.00 s" and paused its stale commands; a review) nor
        looks like a gap (forward: one stale event, though sets came all along). ``begin``: the
        watchdog's look, which starts the wait (the first, or after a step back); the reports'
        looks change nothing (in sim time they read rclpy's clock, which may lag the node's own
        /clock by an instant, and had moved the watchdog's wait back by it; a review)."""
        if self._clock_sub is None:
            steady = time.monotonic_ns()
            if self._last_used_steady is None:
                if not begin:
                    return 0
                self._last_used_steady = steady
            return steady - self._last_used_steady
        if self._last_used_clock is None or now < self._last_used_clock:
            if not begin:
                return 0
            self._last_used_clock = now
        return now - self._last_used_clock

    def _part_interval_ns(self) -> float | None:
        """Median interval between the stamps of the last position parts [ns] (None: fewer than 21)."""
        if len(self._part_stamps) < 21:
            return None
        stamps = list(self._part_stamps)
        return statistics.median(b - a for a, b in zip(stamps, stamps[1:]))

    def _stale_message(self, age_ns: int) -> str:
        what = ("no usable measurement set" if self._answered or self._last_stamp is not None
                else "no measurement set received yet")
        why = self._why_no_set()[1]
        limit = self._config.stale_command_limit
        policy = f"on_stale={self._config.on_stale}" + (f", stale_command_limit={limit:g} s" if limit > 0.0 else "")
        if self._stale_over:  # (stopped: set only after a set answered, until the next)
            policy += " ran out: commanding nothing until a set comes (a kite's actuator bridge flies its fallback)"
        return (f"{what} for {age_ns * 1e-9:.2f} s (measurement_timeout {self._config.measurement_timeout:g} s); "
                + policy + (f"; {why}" if why else ""))

    def _why_no_set(self) -> tuple[str, str]:
        """What the parts taken since the last complete set say about why none completes: a
        kind (what the stale log line is repeated for when it changes) and the text."""
        if self._last_part_ns == 0 and not self._qos_incompatible:
            return "none", (f"no measurement part received at all (on {self.resolve_topic_name(topics.POSITION)} ...: "
                            "check the drivers' topic names, namespace and ROS_DOMAIN_ID)")
        silent = time.monotonic_ns() - self._last_part_ns
        if self._last_part_ns and silent > self._timeout_ns and self._clock_sub is None:  # (sim time: no wall gaps)
            return "silent", f"no measurement part for {silent * 1e-9:.2f} s (wall time)"
        if self._stamp_rejects_since_set and self._stamp_reject is not None:
            topic, offset = self._stamp_reject
            return "stamps", (f"parts dropped for their stamps ({topic} {offset * 1e-9:+.3f} s from this node's clock: "
                              f"{_STAMP_RULE})")
        if self._rejected_since_used and not any(self._parts_since_set.values()):
            return "rejected", (f"the {self._rejected_since_used} set(s) completed since the last one used were "
                                "rejected (non-finite, non-unit quaternion or undecodable: sets_rejected_*)")
        missing = [t for t, n in self._parts_since_set.items() if n == 0]
        mismatched = [t for t in missing if t in self._qos_incompatible]
        if mismatched:
            kinds = ", ".join(sorted({self._qos_incompatible[t] for t in mismatched}))
            fix = (f"the subscriptions are reliable: set qos_overrides.<topic>.subscription.reliability: best_effort "
                   f"for each, e.g. qos_overrides.{self.resolve_topic_name(mismatched[0])}.subscription.reliability"
                   if kinds == "RELIABILITY" else "docs/interface.md, QoS")
            return "qos", f"publishers on {', '.join(mismatched)} offer a QoS this node cannot match ({kinds}; {fix})"
        taken = sum(self._parts_since_set.values())
        if self._ignored_since_set and not taken:
            return "late", (f"{self._ignored_since_set} parts since the last set were for its stamp or before it "
                            "(late or repeated: a driver clock stepping back?)")
        if not taken:
            return "", ""
        if missing:
            return "missing", f"{taken} parts taken since, none on {', '.join(missing)}"
        conflicts = self._sync.counters.conflicts - self._conflict_mark
        if 4 * conflicts > taken:  # a share of the parts, not one stray re-publish (it had said 0.000 ms apart)
            return "conflicts", (f"{conflicts} parts since the last set repeated a stamp with other bytes (two "
                                 "publishers on one topic, or a driver stamping several samples alike): each starts "
                                 "the set at that stamp over")
        stamps = self._newest_part_stamp.values()
        spread = max(stamps) - min(stamps)
        # in ns below a microsecond: stamps made from float seconds differ by a few ns, which
        # "0.000 ms apart" did not show (a review)
        apart = f"{spread} ns" if spread < 1000 else f"{spread * 1e-6:.3f} ms"
        return "mismatch", (f"{taken} parts taken on every topic, but no five share a stamp (exact match; the newest "
                            f"stamps lie {apart} apart)")

    def _level_and_message(self, now: int) -> tuple[bytes, str]:
        fresh_rejects = self.counters["sets_rejected"] - self._reject_mark
        if not self._active:  # a choice of the operator, not a fault
            if self._lifecycle == "finalized":
                return diagnostics.OK, "finalized: not commanding (lifecycle shut down; restart the node to fly)"
            text = f"{self._lifecycle}: not commanding (lifecycle; configure and activate to fly)"
            if fresh_rejects:  # the drivers' fault, not the operator's choice: before it is flown
                return diagnostics.WARN, f"{text}; {fresh_rejects} measurement set(s) rejected since the last report"
            return diagnostics.OK, text
        if self._stale:
            return diagnostics.ERROR, self._stale_message(self._waited_ns(now, begin=False))
        fresh_part_rejects = self.counters["parts_rejected_stamp"] - self._part_reject_mark
        if self._last_status not in (OK, "no_data"):
            return diagnostics.WARN, f"holding the command: {self._last_status}"
        if fresh_rejects:
            return diagnostics.WARN, f"{fresh_rejects} measurement set(s) rejected since the last report"
        if fresh_part_rejects and self._stamp_reject is not None:
            topic, offset = self._stamp_reject
            return diagnostics.WARN, (f"{fresh_part_rejects} measurement part(s) dropped for their stamps since the "
                                      f"last report ({topic} {offset * 1e-9:+.3f} s from this node's clock)")
        failed, late = self._supervisor_missed()
        if failed or late:  # the law flies on, without the choices: said, not silently counted (a review)
            return diagnostics.WARN, (f"the supervisor missed {failed + late} choice(s) since the last report ({failed} "
                                      f"failed: the prediction model; {late} late: supervisor_delay); the law flies on "
                                      "with its last bias")
        if self._qos_incompatible and self._last_stamp is None:
            return diagnostics.WARN, f"waiting for the first measurement set; {self._why_no_set()[1]}"
        if self._last_stamp is None:
            return diagnostics.OK, "waiting for the first measurement set"
        return diagnostics.OK, "tracking"

    def _supervisor_missed(self) -> tuple[int, int]:
        """The supervisor's choices that failed and that came late since the last periodic report
        (a rebuilt node's new supervisor counts from 0)."""
        sup = self._controller
        if not isinstance(sup, ModelPredictiveSupervisor):
            return 0, 0
        mark, failed, late = self._supervisor_mark
        if mark is not sup:
            failed = late = 0
        return sup.failed_plans - failed, sup.late_plans - late

    def _maybe_publish_diagnostics(self, force: bool = False, periodic: bool = False, now: int | None = None) -> None:
        """Publish when the level changed, or when ``force``d; ``periodic`` starts a new
        reporting period (rejections older than it no longer make the level WARN)."""
        now = self.get_clock().now().nanoseconds if now is None else now
        level, message = self._level_and_message(now)
        if not force and level == self._level:
            return
        c = self.counters
        s = self._sync.counters
        interval = self._part_interval_ns()
        if periodic and interval is not None and not self._rate_warned:
            expected = 1e9 / self._config.rate
            if abs(interval - expected) > 0.25 * expected:
                self._rate_warned = True
                self._warned_rate = self._config.rate
                self.get_logger().warning(
                    f"measurement parts are stamped every {interval * 1e-6:.1f} ms (median of the last "
                    f"{len(self._part_stamps) - 1} on {topics.POSITION}), but rate = {self._config.rate:g} Hz says "
                    f"{expected * 1e-6:.1f} ms: set rate to the sensors' (it sets the reference lead and the "
                    "watchdog's period)")
        values = {
            "controller": self._law,
            "status": self._last_status,
            "sets_completed": c["sets_completed"],
            "sets_used": c["sets_used"],
            "sets_held": c["sets_held"],
            "sets_rejected": c["sets_rejected"],
            "sets_rejected_nonfinite": c["sets_rejected_nonfinite"],
            "sets_rejected_quaternion": c["sets_rejected_quaternion"],
            "sets_rejected_undecodable": c["sets_rejected_undecodable"],
            "stream_restarts": c["stream_restarts"],
            "parts_rejected_stamp": c["parts_rejected_stamp"],
            "stamp_check": self._stamp_check,
            "qos_incompatible": c["qos_incompatible"],
            "parts_since_last_set": " ".join(f"{t}:{n}" for t, n in self._parts_since_set.items()),
            "frames": " ".join(f"{t}:{f}" for t, f in self._frames.items()),
            "sync_received": s.received,
            "sync_dropped_sets": s.dropped_sets,
            "sync_dropped_messages": s.dropped_messages,
            "sync_duplicates": s.duplicates,
            "sync_conflicts": s.conflicts,
            "sync_late": s.late,
            "sync_pending": self._sync.pending,
            "sync_restart_candidates": self._sync.restart_candidates,
            "last_stamp_ns": self._last_stamp if self._last_stamp is not None else "",
            "time_since_last_set_s": self._waited_ns(now, begin=False) * 1e-9 if self._last_stamp is not None else "",
            "steering": self._last_command,
            "stale_events": c["stale_events"],
            "stale_commands": c["stale_commands"],
            "stale_commands_stopped": c["stale_commands_stopped"],
            "output_guard": c["output_guard"],
            "callback_errors": c["callback_errors"],
            "parameter_changes": c["parameter_changes"],
            "reference_moves": c["reference_moves"],
            "reference_moving": self._controller.reference_moving,
            "acquisition_moves": self._controller.acquisition_moves,
            "lifecycle_state": self._lifecycle,
            # where its commands go, remapped: kite/steering, or a fallback's kite/steering_fallback
            # (what tells the two controllers' reports apart in a bag, and kite-operator which one it asks)
            "steering_topic": self.resolve_topic_name(topics.STEERING),
            "sets_ignored_inactive": c["sets_ignored_inactive"],
            "activations": c["activations"],
            "command_us_last": self._command_ns_last / 1000.0,
            "command_us_max": self._command_ns_max / 1000.0,
            "set_age_ms_median": statistics.median(self._set_ages) * 1e-6 if self._set_ages else "",
            "part_interval_ms_median": interval * 1e-6 if interval is not None else "",
            "set_age_ms_max": max(self._set_ages) * 1e-6 if self._set_ages else "",
            # the dead time D the adaptive law compensates now (fixed or measured; 0: off)
            "dead_time_ms": self._controller.dead_time_ns * 1e-6 if hasattr(self._controller, "dead_time_ns") else "",
        }
        sup = self._controller
        if isinstance(sup, ModelPredictiveSupervisor):  # its health: is it choosing, in time?
            values.update({
                "supervisor_plans": sup.plans,
                "supervisor_biased_plans": sup.biased_plans,
                "supervisor_failed_plans": sup.failed_plans,
                "supervisor_late_plans": sup.late_plans,
                "supervisor_dropped_plans": sup.dropped_plans,
                "supervisor_plan_ms_last": sup.plan_wall_s[-1] * 1e3 if sup.plan_wall_s else "",
                "supervisor_wait_ms_max": sup.plan_wait_max_s * 1e3,
            })
        st = diagnostics.status(STATUS_NODE, level, message, values, hardware_id=self.get_fully_qualified_name())
        self._pub_diag.publish(diagnostics.array(now, [st]))
        self._level = level
        if periodic:
            self._last_diag_clock = now
            self._reject_mark = c["sets_rejected"]
            self._part_reject_mark = c["parts_rejected_stamp"]
            if isinstance(sup, ModelPredictiveSupervisor):
                self._supervisor_mark = (sup, sup.failed_plans, sup.late_plans)


def _copy(d: ParameterDescriptor) -> ParameterDescriptor:
    # rclpy mutates the descriptor it is given; keep ours reusable after a failed declare
    return ParameterDescriptor(name=d.name, type=d.type, description=d.description,
                               additional_constraints=d.additional_constraints, read_only=d.read_only,
                               floating_point_range=list(d.floating_point_range),
                               integer_range=list(d.integer_range))


# ---------------------------------------------------------------------------- entry point
def spin(executor, wait_s: float = 0.1) -> None:
    """Spin until the context is shut down (SIGINT/SIGTERM), with one reused wait set:
    every callback is called directly (rclpy's executor costs 0.2 - 0.4 ms per callback
    here); parameter services are served through ``executor`` (see ``WaitLoop``). A
    :class:`ControllerNode` picks the subscriptions worth waking up for
    (:meth:`ControllerNode.wake_subscriptions`)."""
    from kite_msgs_py.waitloop import WaitLoop

    wake, first = None, ()
    for node in executor.get_nodes():
        if isinstance(node, ControllerNode):
            wake = node.wake_subscriptions
            first = node.first_subscriptions()
    loop = WaitLoop(executor, wake=wake, first=first)
    while True:
        loop.spin_once(wait_s)  # raises ExternalShutdownException once the context is shut down


USAGE = """usage: kite-controller [-h] [--role {primary,fallback}] [--ros-args -p NAME:=VALUE ... --params-file FILE ...]

The kitetrack controller node (docs/controller_node.md lists every parameter with its range).
With the default autostart:=false it comes up unconfigured and flies once activated
(kite-operator fly, or configure and activate on ~/change_state); -p autostart:=true
configures and activates it at start-up, so that it answers measurement sets at once.

--role fallback: the kite's own controller, on its computer beside kite-actuator-bridge, in hot
standby on the kite's data: named kite_controller_fallback, it sends kite/steering_fallback
(which the bridge flies while kite/steering is silent) and its telemetry under
kite/controller_fallback/ (docs/hardware.md, section 3). Your own -r rules come first."""

#: Node name of ``kite-controller --role fallback``.
FALLBACK_NODE_NAME = "kite_controller_fallback"
#: what ``--role`` takes
ROLES = ("primary", "fallback")


def role_arguments(role: str) -> list[str]:
    """ROS arguments a role adds after the command line's: none for the primary; for the
    fallback its node name and its outputs remapped to
    :data:`kite_msgs_py.topics.FALLBACK_REMAPS`'s names (rcl takes the first rule that matches,
    so a user's own ``-r`` comes first)."""
    if role == "primary":
        return []
    rules = [f"__node:={FALLBACK_NODE_NAME}", *(f"{a}:={b}" for a, b in topics.FALLBACK_REMAPS.items())]
    return ["--ros-args", *(arg for rule in rules for arg in ("-r", rule))]


def _role(own: list[str]) -> tuple[str | None, str]:
    """(role, "") from the arguments before ``--ros-args``, or (None, why not)."""
    role, rest = "primary", list(own)
    if rest and rest[0].startswith("--role="):
        role, rest = rest[0].split("=", 1)[1], rest[1:]
    elif rest and rest[0] == "--role":
        if len(rest) < 2:
            return None, "argument --role: expected one of primary, fallback"
        role, rest = rest[1], rest[2:]
    if role not in ROLES:
        return None, f"argument --role: invalid choice: {role!r} (choose from primary, fallback)"
    if rest:
        return None, (f"unrecognized arguments: {' '.join(rest)} (ROS arguments follow --ros-args; --help for the "
                      "usage)")
    return role, ""


def main(args: list[str] | None = None) -> int:
    """Console script ``kite-controller``: spin until SIGINT/SIGTERM (exit 0); an invalid
    start-up parameter prints one line on stderr and exits 2. ``-h``/``--help`` prints the
    usage and starts nothing; ``--role fallback`` adds :func:`role_arguments`; any other
    argument before ``--ros-args`` is refused (a node started by a stray word would take the
    kite)."""
    from kite_sim.nodes import keep_running_on_hangup, node_args, print_help

    argv = list(args if args is not None else sys.argv)
    own, _ = node_args(argv[1:])
    if any(arg in ("-h", "--help") for arg in own):  # (after --role too)
        print_help(USAGE)  # (`| head` had ended in a BrokenPipeError traceback; a review)
        return 0
    role, why = _role(own)
    if role is None:
        print(f"kite-controller: error: {why}", file=sys.stderr, flush=True)
        return 2
    argv = [argv[0], *argv[1 + len(own):], *role_arguments(role)]
    why = init_rclpy(argv)
    if why is not None:
        print(f"kite-controller: error: {why}", file=sys.stderr, flush=True)
        return 2
    node = None
    code = 0
    try:
        from kite_msgs_py.rosnode import params_file_refusal, participant_kept

        with participant_kept():  # (the probe's participant is the node's: its name never twice in the graph)
            if (problem := params_file_refusal(argv, NODE_NAME)) is not None:
                raise StartupError(problem)  # (before the node is built: it may activate itself, autostart)
            node = ControllerNode()
        keep_running_on_hangup(node, "flying on")  # the kite would lose its controller
        gc.freeze()  # start-up objects out of the collector's way: shorter pauses per set
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin(executor)
    except StartupError as exc:
        print(f"kite-controller: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    except ParameterException as exc:  # rclpy's own (use_sim_time:=maybe)
        print(f"kite-controller: error: {str(exc).splitlines()[0]}", file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # SIGINT/SIGTERM arrived while the node was being built: a clean stop
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
