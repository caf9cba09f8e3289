"""Topic names, message types and frame ids of the interface contract.

This module is the only place in kitetrack that spells a topic string; everything else
imports the constants. ``docs/interface.md`` documents the same table for people.

Names are *relative* (no leading slash) so that a namespace pushed onto a node applies to
them; only ``/diagnostics`` and ``/clock`` are absolute, as ROS tooling expects them there.
Bags store absolute names (``/kite/position``); :func:`absolute` makes them.

Pure Python; importing this module does not import rclpy.
"""

from __future__ import annotations

import functools

__all__ = [
    "FRAME_GROUND",
    "POSITION",
    "VELOCITY",
    "ACCELERATION",
    "APPARENT_WIND",
    "ATTITUDE",
    "STEERING",
    "POWER_SETTING",
    "REEL_SPEED",
    "WIND",
    "REFERENCE",
    "TRACKING",
    "WEIGHTS",
    "SIM_TRUTH",
    "SIM_TETHER",
    "DIAGNOSTICS",
    "CLOCK",
    "HIL_NAMESPACE",
    "HIL_DIAGNOSTICS",
    "MEASUREMENT_TOPICS",
    "COMMAND_TOPICS",
    "TELEMETRY_TOPICS",
    "REFERENCE_PATH",
    "ALL_TOPICS",
    "BAG_TOPICS",
    "RECORDED_TOPICS",
    "TYPES",
    "TRACKING_NAMES",
    "SIM_TRUTH_NAMES",
    "WEIGHT_AXES",
    "WEIGHT_COUNT",
    "REFERENCE_PATH_POINTS",
    "weight_names",
    "message_type",
    "message_modules",
    "absolute",
    "relative",
    "split_namespace",
    "kite_namespace",
    "SIM_STATE",
    "SIM_ACK",
    "SIM_TOPICS",
    "SIM_TYPES",
    "SIM_STATE_NAMES",
    "SIM_ACK_NAMES",
    "VIZ_KITE_POSE",
    "VIZ_KITE_TRAIL",
    "VIZ_REFERENCE_PATH",
    "VIZ_REFERENCE_POINT",
    "VIZ_MARKERS",
    "VIZ_TYPES",
    "VIZ_TOPICS",
    "NAV_ODOMETRY",
    "NAV_IMU",
    "NAV_WIND",
    "NAV_TYPES",
    "NAV_TOPICS",
    "ACTUATOR_COMMAND",
    "ACTUATOR_TYPES",
    "ACTUATOR_TOPICS",
    "ACTUATOR_MESSAGE_TYPES",
    "STEERING_FALLBACK",
    "FALLBACK_REMAPS",
    "FALLBACK_TYPES",
    "FALLBACK_TOPICS",
    "CONTRACT_NAMES",
]

#: The ground frame: origin at the tether's ground attachment, x downwind, z up.
FRAME_GROUND = "ground"

# --- the measurement set (sensors -> controller); one sample = five messages, one stamp
POSITION = "kite/position"  #: r [m]
VELOCITY = "kite/velocity"  #: ṙ [m/s]
ACCELERATION = "kite/acceleration"  #: kinematic r̈ [m/s²]
APPARENT_WIND = "kite/apparent_wind"  #: v_w − ṙ [m/s]
ATTITUDE = "kite/attitude"  #: body → ground quaternion (x, y, z, w)

# --- commands (controller / operator -> plant)
STEERING = "kite/steering"  #: u [rad], positive turns counter-clockwise about r/|r|
POWER_SETTING = "kite/power_setting"  #: θ_p [rad]
REEL_SPEED = "winch/reel_speed"  #: reel-out speed [m/s], positive out

# --- environment (sensor/turbulence node -> plant)
WIND = "wind"  #: wind velocity at the kite [m/s]

# --- controller output besides the command, and telemetry
REFERENCE = "kite/controller/reference"  #: γ_t on the unit sphere [-]
TRACKING = "kite/controller/tracking"  #: JointState of named scalars, see TRACKING_NAMES
WEIGHTS = "kite/controller/weights"  #: JointState of estimator weights, see weight_names()
#: the whole reference curve γ_t on the unit sphere [-], latched (transient local): published
#: when the controller is built, and again whenever a parameter change rebuilds it
REFERENCE_PATH = "kite/controller/reference_path"

# --- plant-side simulation truth (never read by the controller)
SIM_TRUTH = "sim/truth"  #: JointState of named scalars, see SIM_TRUTH_NAMES
#: the tether's shape: the ground attachment, then every node up to the kite [m], a Path per
#: sample (only with kite-plant's ros.publish_tether; kite-fly --viz turns it on and records it)
SIM_TETHER = "sim/tether"

# --- ROS-wide, absolute by convention
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"

# --- kite-fly --wall-clock: kite-controller runs in this namespace behind kite-clock-bridge,
# which maps the sim graph's stamps to the wall clock and back (docs/ros.md, "Real time")
HIL_NAMESPACE = "/hil"
#: where that controller's /diagnostics are remapped to (the bridge returns them restamped)
HIL_DIAGNOSTICS = HIL_NAMESPACE + DIAGNOSTICS

#: The five topics of one measurement set, in MeasurementSet field order.
MEASUREMENT_TOPICS: tuple[str, ...] = (POSITION, VELOCITY, ACCELERATION, APPARENT_WIND, ATTITUDE)
COMMAND_TOPICS: tuple[str, ...] = (STEERING, POWER_SETTING, REEL_SPEED)
TELEMETRY_TOPICS: tuple[str, ...] = (REFERENCE, TRACKING, WEIGHTS)

#: Message type of every topic, as ROS spells it ("pkg/msg/Type").
TYPES: dict[str, str] = {
    POSITION: "geometry_msgs/msg/PointStamped",
    VELOCITY: "geometry_msgs/msg/Vector3Stamped",
    ACCELERATION: "geometry_msgs/msg/Vector3Stamped",
    APPARENT_WIND: "geometry_msgs/msg/Vector3Stamped",
    ATTITUDE: "geometry_msgs/msg/QuaternionStamped",
    STEERING: "std_msgs/msg/Float64",
    POWER_SETTING: "std_msgs/msg/Float64",
    REEL_SPEED: "std_msgs/msg/Float64",
    WIND: "geometry_msgs/msg/Vector3Stamped",
    REFERENCE: "geometry_msgs/msg/PointStamped",
    TRACKING: "sensor_msgs/msg/JointState",
    WEIGHTS: "sensor_msgs/msg/JointState",
    REFERENCE_PATH: "nav_msgs/msg/Path",
    SIM_TRUTH: "sensor_msgs/msg/JointState",
    SIM_TETHER: "nav_msgs/msg/Path",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    CLOCK: "rosgraph_msgs/msg/Clock",
}

ALL_TOPICS: tuple[str, ...] = tuple(TYPES)

#: What the in-process runner records (issue 4's list plus telemetry), in this order.
BAG_TOPICS: tuple[str, ...] = (*MEASUREMENT_TOPICS, STEERING, REFERENCE, WIND, TRACKING, WEIGHTS)

#: What the ROS recorder records: the above plus the other commands, the plant truth and
#: diagnostics, and the latched reference path. /clock is not recorded: every bag message's
#: log time already is sim time.
RECORDED_TOPICS: tuple[str, ...] = (*BAG_TOPICS, POWER_SETTING, REEL_SPEED, SIM_TRUTH, DIAGNOSTICS, REFERENCE_PATH)

# --- internal lockstep topics of the simulated graph (kite-plant <-> kite-sensors only;
# not part of what a controller or hardware sees, not recorded; see docs/ros.md)
SIM_STATE = "sim/state"  #: plant -> sensors: one event instant (truth readout at samples), JointState
SIM_ACK = "sim/ack"  #: sensors -> plant: what was released at that instant, and the gust grid, JointState

#: Types of the internal simulation topics (kept apart from TYPES, the contract's table).
SIM_TYPES: dict[str, str] = {
    SIM_STATE: "sensor_msgs/msg/JointState",
    SIM_ACK: "sensor_msgs/msg/JointState",
}
SIM_TOPICS: tuple[str, ...] = tuple(SIM_TYPES)

# --- the view of a flight for RViz / Foxglove (kite-viz; derived from the contract topics
# above, in metres in the ground frame; not read by any node of the loop; recorded only by
# kite-fly --viz)
VIZ_KITE_POSE = "viz/kite_pose"  #: r [m] and the attitude, PoseStamped
VIZ_KITE_TRAIL = "viz/kite_trail"  #: r over the last ``viz.trail_duration`` [m], Path
VIZ_REFERENCE_PATH = "viz/reference_path"  #: γ_t·|r| [m], Path, latched; re-sent as |r| changes
VIZ_REFERENCE_POINT = "viz/reference_point"  #: γ_t·|r| of the set it answers [m], PointStamped
VIZ_MARKERS = "viz/markers"  #: ground station, line of sight ground → kite, MarkerArray

#: Types of the view's topics (kept apart from TYPES, the contract's table).
VIZ_TYPES: dict[str, str] = {
    VIZ_KITE_POSE: "geometry_msgs/msg/PoseStamped",
    VIZ_KITE_TRAIL: "nav_msgs/msg/Path",
    VIZ_REFERENCE_PATH: "nav_msgs/msg/Path",
    VIZ_REFERENCE_POINT: "geometry_msgs/msg/PointStamped",
    VIZ_MARKERS: "visualization_msgs/msg/MarkerArray",
}
VIZ_TOPICS: tuple[str, ...] = tuple(VIZ_TYPES)

# --- what kite-nav-adapter reads from a kite's navigation sensors (an INS/GNSS driver's own
# messages, in ROS's conventions: REP 103/105/145) and turns into the measurement topics
# above; remap them onto the driver's names (``-r nav/odometry:=/ins/odom``). Not part of
# the contract a controller sees; not recorded.
NAV_ODOMETRY = "nav/odometry"  #: the sensor's pose and velocity, nav_msgs/Odometry (ENU)
NAV_IMU = "nav/imu"  #: its body rates and specific force, sensor_msgs/Imu
NAV_WIND = "nav/wind"  #: wind velocity at the kite [m/s], ENU (or frame ``ground``), Vector3Stamped

#: Types of the navigation inputs (kept apart from TYPES, the contract's table).
NAV_TYPES: dict[str, str] = {
    NAV_ODOMETRY: "nav_msgs/msg/Odometry",
    NAV_IMU: "sensor_msgs/msg/Imu",
    NAV_WIND: "geometry_msgs/msg/Vector3Stamped",
}
NAV_TOPICS: tuple[str, ...] = tuple(NAV_TYPES)

# --- what kite-actuator-bridge sends the steering actuator's driver: kite/steering in the
# actuator's units, with a fail-safe of its own when the commands stop; remap it onto the
# driver's (``-r actuator/command:=steering_controller/commands``, the input of ros2_control's
# forward_command_controller). Not part of the contract a controller sees; kite-record's group
# ``actuator`` records it.
ACTUATOR_COMMAND = "actuator/command"  #: offset + scale·u [actuator unit], Float64MultiArray (or Float64)

#: Types of the actuator's side (kept apart from TYPES, the contract's table); the bridge
#: sends std_msgs/msg/Float64 instead with ``bridge.message: float64``.
ACTUATOR_TYPES: dict[str, str] = {
    ACTUATOR_COMMAND: "std_msgs/msg/Float64MultiArray",
}
ACTUATOR_TOPICS: tuple[str, ...] = tuple(ACTUATOR_TYPES)
#: the type of ACTUATOR_COMMAND for each ``bridge.message`` (what a recorder or the actuator's
#: driver must subscribe it with: a reader of the other type does not match)
ACTUATOR_MESSAGE_TYPES: dict[str, str] = {
    "multi_array": "std_msgs/msg/Float64MultiArray",
    "float64": "std_msgs/msg/Float64",
}

# --- the fallback controller: a second kite-controller on the kite's computer, in hot standby
# on the kite's own data (``kite-controller --role fallback``: these remaps, and the node name
# kite_controller_fallback), whose commands kite-actuator-bridge flies while kite/steering is
# silent. Its outputs keep apart from the primary's so that no reader mixes the two; kite-record's
# group ``fallback`` records them.
STEERING_FALLBACK = "kite/steering_fallback"  #: the fallback controller's u [rad], std_msgs/Float64
#: the primary controller's output names → the fallback controller's
FALLBACK_REMAPS: dict[str, str] = {
    STEERING: STEERING_FALLBACK,
    REFERENCE: "kite/controller_fallback/reference",
    TRACKING: "kite/controller_fallback/tracking",
    WEIGHTS: "kite/controller_fallback/weights",
    REFERENCE_PATH: "kite/controller_fallback/reference_path",
}
#: Types of the fallback controller's outputs (its primary's, kept apart from TYPES)
FALLBACK_TYPES: dict[str, str] = {FALLBACK_REMAPS[t]: TYPES[t] for t in FALLBACK_REMAPS}
FALLBACK_TOPICS: tuple[str, ...] = tuple(FALLBACK_TYPES)

#: Every relative name this stack publishes or reads (contract, simulation, view, navigation,
#: actuator, fallback controller)
CONTRACT_NAMES: frozenset[str] = frozenset((*TYPES, *SIM_TYPES, *VIZ_TYPES, *NAV_TYPES, *ACTUATOR_TYPES,
                                            *FALLBACK_TYPES))
#: the same, longest first: a name under a namespace is matched whole (nav/wind before wind)
_NAMES_LONGEST_FIRST: tuple[str, ...] = tuple(sorted(CONTRACT_NAMES, key=len, reverse=True))

#: Names of SIM_STATE's ``JointState.position`` (header.stamp = the event instant [ns]).
SIM_STATE_NAMES: tuple[str, ...] = (
    "sampled",  # 1: a sample instant, the readout below is valid; 0: release/command instant only
    "final",  # 1: the run is over (no readout); the plant publishes no further instant
    "wind_request",  # 1: asks for the exact wind segment [segment_t0, segment_t1] (hint-dependent models)
    "segment_t0", "segment_t1",  # [s], the plant's own float times of the segment asked for
    "hint_x", "hint_y", "hint_z", "hint_airspeed",  # wind-model hints at segment_t0 [m], [m/s]
    "time",  # plant time [s]
    "position_x", "position_y", "position_z",
    "velocity_x", "velocity_y", "velocity_z",
    "acceleration_x", "acceleration_y", "acceleration_z",
    "wind_x", "wind_y", "wind_z",
    "apparent_wind_x", "apparent_wind_y", "apparent_wind_z",
    "pod_x", "pod_y", "pod_z",
    "attitude_x", "attitude_y", "attitude_z", "attitude_w",
    "angle_of_attack", "tether_length",
    "ground_force_x", "ground_force_y", "ground_force_z",
    "node_count",
)

#: Names of SIM_ACK's ``JointState.position``; ``velocity`` holds (stamp [ns], publish wall
#: time [ns, CLOCK_MONOTONIC]) pairs of the sets released at the instant, ``effort`` the gust
#: values (3 per grid point, from grid index ``gust_first``, or the segment's samples).
SIM_ACK_NAMES: tuple[str, ...] = (
    "hello",  # 1: not an answer to an instant: the sensors are ready (sent until the first instant)
    "next_release_ns",  # when the oldest pending set is due [ns], -1 when none
    "next_sample_ns",  # next grid sample time [ns]
    "gust_first",  # grid index of the first gust value in effort, -1 when none
    "segment",  # 1: effort is the exact segment asked for by a wind_request
    "segment_t0", "segment_dt",  # the segment's first sample time and spacing [s]
)

#: Names of the scalars in TRACKING's ``JointState.position`` (units in docs/interface.md).
#: Consumers look values up by name, so appending a name later breaks nobody.
TRACKING_NAMES: tuple[str, ...] = (
    "tracking_error",  # e = P(θ − θ_t) + Iμ of (4.9) [-]
    "modified_tracking_error",  # e_m = e − ζ of (4.15) [-]
    "turning_angle",  # θ, cumulative [rad]
    "reference_turning_angle",  # θ_t(s_c) [rad]
    "signed_tracking_error",  # μ, signed linear tracking error on the unit sphere [-]
    "signed_tracking_error_rate",  # dμ/dt [1/s]
    "corrected_path_length",  # s_c on the unit sphere, cumulative over laps [-]
    "turning_angle_rate",  # dθ/dt at u* [rad/s]
    "reference_turning_angle_rate",  # dθ_t/dt [rad/s]
    "steering_unlimited",  # u* + ũ before the limits [rad]
    "control_effectiveness",  # B̂ = Σ λ_i ŵ_i·b [rad/s per rad]
    "command_held",  # 1 when the answer held the command (status not ok: a guard, a stale stamp), else 0 [-]
    # the answering clock minus the stamp when the set was answered (NaN: that clock had not
    # started); the latency the set had when answered, per set, as set_age_ms_* on /diagnostics [s]
    "set_age",
)

#: Names of the scalars in SIM_TRUTH's ``JointState.position``.
SIM_TRUTH_NAMES: tuple[str, ...] = (
    "tether_length",  # [m]
    "ground_force",  # tether force at the ground attachment, magnitude [N]
    "node_count",  # number of tether nodes [-]
    "reel_speed",  # the winch's reel speed at the sample, reel-out positive [m/s]
    "power_setting",  # the power setting θ_p flown from the sample on [rad] (the pumping winch changes it)
    "winch_recovering",  # 1 while a pumping reel-in powers the kite up for its airspeed (from the sample on), else 0 [-]
)

#: Body-frame control derivatives estimated by the controller, one B-spline network each.
WEIGHT_AXES: tuple[str, ...] = ("cx", "cy", "cz")
#: Default number of weights per network: 21 uniform knots of order 3 give 22 basis functions
#: (docs/controller.md, deviation 8); messages may carry any count.
WEIGHT_COUNT = 22
#: Poses of REFERENCE_PATH: evenly spaced in s over one period from s = 0 (L/400 ≈ 0.0033
#: apart on the unit sphere, about a metre at 300 m).
REFERENCE_PATH_POINTS = 400


@functools.lru_cache(maxsize=8)
def weight_names(count: int = WEIGHT_COUNT) -> tuple[str, ...]:
    """Names ``cx_0 … cx_{n-1}, cy_0 …, cz_0 …`` of WEIGHTS' ``JointState.position``."""
    return tuple(f"{axis}_{i}" for axis in WEIGHT_AXES for i in range(count))


def message_type(topic: str) -> str:
    """Message type name ("pkg/msg/Type") of a contract topic, relative or absolute.

    Raises KeyError naming the topic if it is not part of the contract.
    """
    tables = (TYPES, SIM_TYPES, VIZ_TYPES, NAV_TYPES, ACTUATOR_TYPES, FALLBACK_TYPES)
    key = topic if any(topic in t for t in tables) else relative(topic)
    try:
        return next(t[key] for t in tables if key in t)
    except StopIteration:
        raise KeyError(f"{topic!r} is not a contract topic") from None


def message_modules(viz: bool = False) -> tuple[str, ...]:
    """The Python modules ("pkg.msg") of every contract, simulation and navigation topic's type
    (and the view's with ``viz``), sorted: what a ROS 2 graph of this stack imports."""
    tables = (TYPES, SIM_TYPES, NAV_TYPES, *((VIZ_TYPES,) if viz else ()))
    return tuple(sorted({t.split("/")[0] + ".msg" for table in tables for t in table.values()}))


def absolute(topic: str, namespace: str = "") -> str:
    """Fully qualified name as ROS resolves it and bags store it.

    ``absolute("kite/position")`` is ``/kite/position``; with ``namespace="/kite1"`` it is
    ``/kite1/kite/position``. Already absolute names (``/clock``) are returned unchanged,
    as ROS does not push a namespace onto them.
    """
    if topic.startswith("/"):
        return topic
    ns = namespace.strip("/")
    return f"/{ns}/{topic}" if ns else f"/{topic}"


def split_namespace(topic: str) -> tuple[str, str]:
    """(namespace, relative contract name) of an absolute topic a bag stores, e.g.
    ``/kite1/kite/position`` → (``/kite1``, ``kite/position``); ``/diagnostics`` and
    ``/clock`` → ("", itself). A name that ends in no contract topic is returned as
    ("", name without the leading slash)."""
    if topic in (DIAGNOSTICS, CLOCK):
        return "", topic
    body = topic.lstrip("/")
    # longest first: nav/wind before wind (it had split as another kite's wind under /kite1/nav, and
    # kite-replay dropped the adapter's input; a review)
    for name in _NAMES_LONGEST_FIRST:
        if body == name:
            return "", name
        if body.endswith("/" + name):
            return "/" + body[: -len(name) - 1], name
    return "", body


def kite_namespace(bag_topics, namespace: str | None = None) -> str | None:
    """The namespace of the kite to read from a bag ("" for the root), from the names its
    messages are on: ``namespace`` (normalised, "/kite1" or "kite1") if the kite's positions
    are under it, else the only namespace that has them (a hardware bag recorded under
    ``/kite1``), None when none has. ValueError (one line naming the choices) when it has
    several and none was chosen, or not the one chosen."""
    kites = sorted({ns for ns, rel in map(split_namespace, bag_topics) if rel == POSITION})
    if namespace is not None:
        namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
        if namespace not in kites:
            raise ValueError(f"no {POSITION} under namespace {namespace or '/'!r} (the bag has "
                             f"{', '.join(k or '/' for k in kites) or 'none'})")
        return namespace
    if len(kites) > 1:
        raise ValueError(f"the bag holds several kites ({', '.join(k or '/' for k in kites)}); choose one with "
                         "--namespace")
    return kites[0] if kites else None


def relative(topic: str, namespace: str = "") -> str:
    """Inverse of :func:`absolute` for names under ``namespace``: ``/kite/position`` →
    ``kite/position``. ``/diagnostics`` and ``/clock`` stay absolute."""
    if topic in (DIAGNOSTICS, CLOCK) or not topic.startswith("/"):
        return topic
    ns = namespace.strip("/")
    prefix = f"/{ns}/" if ns else "/"
    if not topic.startswith(prefix):
        raise ValueError(f"{topic!r} is not under namespace {namespace!r}")
    return topic[len(prefix):]
