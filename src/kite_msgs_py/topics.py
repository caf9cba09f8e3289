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
    "DIAGNOSTICS",
    "CLOCK",
    "MEASUREMENT_TOPICS",
    "COMMAND_TOPICS",
    "TELEMETRY_TOPICS",
    "ALL_TOPICS",
    "BAG_TOPICS",
    "RECORDED_TOPICS",
    "TYPES",
    "TRACKING_NAMES",
    "SIM_TRUTH_NAMES",
    "WEIGHT_AXES",
    "WEIGHT_COUNT",
    "weight_names",
    "message_type",
    "absolute",
    "relative",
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

# --- plant-side simulation truth (never read by the controller)
SIM_TRUTH = "sim/truth"  #: JointState of named scalars, see SIM_TRUTH_NAMES

# --- ROS-wide, absolute by convention
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"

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
    SIM_TRUTH: "sensor_msgs/msg/JointState",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    CLOCK: "rosgraph_msgs/msg/Clock",
}

ALL_TOPICS: tuple[str, ...] = tuple(TYPES)

#: What the in-process runner records (issue 4's list plus telemetry), in this order.
BAG_TOPICS: tuple[str, ...] = (*MEASUREMENT_TOPICS, STEERING, REFERENCE, WIND, TRACKING, WEIGHTS)

#: What the ROS recorder records: the above plus the other commands, the plant truth and
#: diagnostics. /clock is not recorded: every bag message's log time already is sim time.
RECORDED_TOPICS: tuple[str, ...] = (*BAG_TOPICS, POWER_SETTING, REEL_SPEED, SIM_TRUTH, DIAGNOSTICS)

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
)

#: Names of the scalars in SIM_TRUTH's ``JointState.position``.
SIM_TRUTH_NAMES: tuple[str, ...] = (
    "tether_length",  # [m]
    "ground_force",  # tether force at the ground attachment, magnitude [N]
    "node_count",  # number of tether nodes [-]
)

#: Body-frame control derivatives estimated by the controller, one B-spline network each.
WEIGHT_AXES: tuple[str, ...] = ("cx", "cy", "cz")
#: Default number of weights per network (21 uniform knots); messages may carry any count.
WEIGHT_COUNT = 21


@functools.lru_cache(maxsize=8)
def weight_names(count: int = WEIGHT_COUNT) -> tuple[str, ...]:
    """Names ``cx_0 … cx_{n-1}, cy_0 …, cz_0 …`` of WEIGHTS' ``JointState.position``."""
    return tuple(f"{axis}_{i}" for axis in WEIGHT_AXES for i in range(count))


def message_type(topic: str) -> str:
    """Message type name ("pkg/msg/Type") of a contract topic, relative or absolute.

    Raises KeyError naming the topic if it is not part of the contract.
    """
    key = topic if topic in TYPES else relative(topic)
    try:
        return TYPES[key]
    except KeyError:
        raise KeyError(f"{topic!r} is not a contract topic") from None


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
