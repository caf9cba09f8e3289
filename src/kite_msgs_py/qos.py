"""QoS of every contract topic.

Why these choices:

* Measurement, command, reference and telemetry topics are **reliable, keep-last 1000,
  volatile**. The sim graph runs in lockstep: the plant takes no step before the
  controller has answered the previous measurement set, so a single lost message would
  stall the loop until the timeout, and a lost command would break ROS ↔ in-process
  equivalence. The recorder is not part of the lockstep, and a reliable writer with
  keep-last history drops samples a slow reader has not acknowledged once the history is
  full: with depth 10 a recorder starved for ~0.3 s on a busy machine lost messages (2 of 7
  runs). Depth 1000 per topic (100 s of a 10 Hz topic) keeps every sample for a lagging
  recorder, costs a few hundred kB, and changes nothing in lockstep, where at most one
  message per topic is in flight. Volatile: a node that starts late must not act on stale
  history.
* ``/clock``: reliable, keep-last 1, volatile. Only the newest time matters; reliable on
  the publisher side is compatible with rclpy's own TimeSource subscription, which is
  best effort with depth 1.
* ``/diagnostics``: reliable, keep-last 100, volatile, like ROS' diagnostic tools (they keep
  10) but deep enough for a recorder that kite-plant lets fall 250 samples behind.
* The reference path (the whole curve, sent once per controller build) and the view's
  reference path: reliable, keep-last 1, **transient local** ("latched"): a viewer or
  recorder that starts later still gets the curve being flown. Only the newest matters.
* The view's other topics (``viz/*``): reliable, keep-last 10, volatile; nothing waits on them.

The table is plain data (:class:`QosSpec`) so that the bag writer can store the offered
QoS without importing rclpy; :func:`qos_profile` builds the ``rclpy.qos.QoSProfile``.
"""

from __future__ import annotations

import dataclasses

from . import topics

__all__ = ["QosSpec", "RELIABLE_DATA", "RELIABLE_10", "CLOCK_QOS", "DIAGNOSTICS_QOS", "LATCHED", "SENSOR_INPUT", "QOS", "qos_spec", "qos_profile"]


@dataclasses.dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data.

    reliability : "reliable" | "best_effort"
    durability : "volatile" | "transient_local"
    depth : keep-last history depth [messages]
    """

    reliability: str = "reliable"
    durability: str = "volatile"
    depth: int = 10

    def to_rosbag2(self) -> dict:
        """The profile as rosbag2 metadata version 9 (Jazzy) stores it in
        ``offered_qos_profiles``: policy names in lower case; zero durations mean
        "unspecified", i.e. the rmw default (infinite)."""
        zero = {"sec": 0, "nsec": 0}
        return {
            "history": "keep_last",
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": dict(zero),
            "lifespan": dict(zero),
            "liveliness": "automatic",
            "liveliness_lease_duration": dict(zero),
            "avoid_ros_namespace_conventions": False,
        }


#: data topics: deep enough that a lagging recorder loses nothing (see above)
RELIABLE_DATA = QosSpec("reliable", "volatile", 1000)
RELIABLE_10 = QosSpec("reliable", "volatile", 10)
CLOCK_QOS = QosSpec("reliable", "volatile", 1)
#: 100, not ROS' usual 10: kite-plant lets a stopped recorder fall 250 samples (25 s at 10 Hz)
#: behind before it waits for it, ~25 reports of each node's 1-Hz status (depth does not
#: enter QoS matching: readers of depth 10 still match)
DIAGNOSTICS_QOS = QosSpec("reliable", "volatile", 100)
LATCHED = QosSpec("reliable", "transient_local", 1)
SENSOR_INPUT = QosSpec("best_effort", "volatile", 100)

#: QoS of every contract topic (relative names, as in :mod:`kite_msgs_py.topics`).
QOS: dict[str, QosSpec] = {
    **{t: RELIABLE_DATA for t in topics.ALL_TOPICS},
    topics.CLOCK: CLOCK_QOS,
    topics.DIAGNOSTICS: DIAGNOSTICS_QOS,
    topics.REFERENCE_PATH: LATCHED,
    **{t: RELIABLE_10 for t in topics.VIZ_TOPICS},
    topics.VIZ_REFERENCE_PATH: LATCHED,
    # internal lockstep topics: reliable like the data they pace (one message in flight per instant)
    **{t: RELIABLE_10 for t in topics.SIM_TOPICS},
    # kite-nav-adapter's inputs: best effort, which matches a driver's reliable publisher and
    # its best-effort one (rclcpp's SensorDataQoS) alike; deep enough for a 200-Hz IMU's burst
    **{t: SENSOR_INPUT for t in topics.NAV_TOPICS},
    # kite-actuator-bridge's output: reliable, keep-last 10, volatile, as rclcpp's
    # SystemDefaultsQoS that ros2_control's forward_command_controller reads with (a reliable
    # writer matches a best-effort reader too)
    **{t: RELIABLE_10 for t in topics.ACTUATOR_TOPICS},
}
# the fallback controller's outputs: the QoS of the primary's names they are remapped from
QOS.update({fallback: QOS[primary] for primary, fallback in topics.FALLBACK_REMAPS.items()})


def qos_spec(topic: str) -> QosSpec:
    """QoS spec of a contract topic (relative or absolute without namespace)."""
    key = topic if topic in QOS else topics.relative(topic)
    try:
        return QOS[key]
    except KeyError:
        raise KeyError(f"{topic!r} is not a contract topic") from None


def qos_profile(topic: str, reliability: str | None = None):
    """``rclpy.qos.QoSProfile`` for a contract topic; pass it to create_publisher /
    create_subscription so both ends agree. ``reliability`` ("reliable" / "best_effort")
    overrides the table's (kite-fly's lockstep graph reads kite-nav-adapter's best-effort
    inputs reliable)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    spec = qos_spec(topic)
    if reliability is not None:
        if reliability not in ("reliable", "best_effort"):
            raise ValueError(f"reliability {reliability!r} is not 'reliable' or 'best_effort'")
        spec = dataclasses.replace(spec, reliability=reliability)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE if spec.durability == "volatile" else DurabilityPolicy.TRANSIENT_LOCAL,
    )
