"""NumPy ↔ ROS message conversions of the interface contract.

All conversions are exact: stamps are integer nanoseconds mapped to
``builtin_interfaces/Time`` (sec, nanosec) without floating point, and vectors are
copied as float64 values (bit-exact both ways). Every stamped message uses the frame id
``ground`` unless told otherwise.

This module imports the message classes (not rclpy itself); it needs no ``rclpy.init``.
The contract's CDR side (bytes of the same messages, and back) is :mod:`kite_msgs_py.cdr`,
which needs no ROS at all; its functions are re-exported here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, PoseStamped, QuaternionStamped, Vector3Stamped
from nav_msgs.msg import Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Header

from . import cdr as _cdr
from . import topics
from .cdr import (  # noqa: F401  (re-exported: the contract's CDR side, ROS-free)
    _NS_PER_S,
    _measurement_parts,
    _path_arrays,
    _tracking_names,
    _weight_vector,
    _xyz,
    cdr_clock,
    cdr_float64,
    cdr_measurement,
    cdr_path,
    cdr_point_stamped,
    cdr_pose_stamped,
    cdr_quaternion_stamped,
    cdr_reference_path,
    cdr_scalars,
    cdr_tracking,
    cdr_vector3_stamped,
    cdr_weights,
    clock_from_cdr,
    curve_frames,
    diagnostics_from_cdr,
    float64_from_cdr,
    frame_from_cdr,
    joint_state_from_cdr,
    measurement_from_cdr,
    quaternion_from_cdr,
    scalars_from_cdr,
    stamp_from_cdr,
    vector_from_cdr,
    weights_from_cdr,
)
from .measurement import MeasurementSet

__all__ = [
    "time_from_ns",
    "ns_from_time",
    "make_header",
    "stamp_ns",
    "point_stamped",
    "vector3_stamped",
    "quaternion_stamped",
    "vector_from_msg",
    "quaternion_from_msg",
    "measurement_to_msgs",
    "measurement_from_msgs",
    "odometry_to_msg",
    "odometry_from_msg",
    "imu_to_msg",
    "imu_from_msg",
    "float64_msg",
    "value_from_float64",
    "reference_to_msg",
    "reference_from_msg",
    "pose_stamped",
    "path_to_msg",
    "path_from_msg",
    "reference_path_to_msg",
    "wind_to_msg",
    "wind_from_msg",
    "scalars_to_msg",
    "scalars_from_msg",
    "tracking_to_msg",
    "weights_to_msg",
    "weights_from_msg",
    "clock_msg",
    "ns_from_clock",
    "msg_to_dict",
    *_cdr.__all__,  # curve_frames and the CDR encoders and decoders
]


# ------------------------------------------------------------------ stamps
def time_from_ns(ns: int) -> Time:
    """``builtin_interfaces/Time`` of an integer time [ns]; exact, also for negative ns
    (sec rounds down, nanosec stays in [0, 1e9) as ROS requires)."""
    sec, nanosec = divmod(int(ns), _NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_time(stamp: Time) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``; exact."""
    return int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)


def make_header(stamp: int, frame_id: str = topics.FRAME_GROUND) -> Header:
    """``std_msgs/Header`` with ``stamp`` [ns] and ``frame_id``."""
    return Header(stamp=time_from_ns(stamp), frame_id=frame_id)


def stamp_ns(msg) -> int:
    """``header.stamp`` of any stamped message [ns]."""
    return ns_from_time(msg.header.stamp)


# ------------------------------------------------------------------ geometry


def point_stamped(stamp: int, xyz, frame_id: str = topics.FRAME_GROUND) -> PointStamped:
    """``geometry_msgs/PointStamped`` of a (3,) position [m] at ``stamp`` [ns]."""
    msg = PointStamped(header=make_header(stamp, frame_id))
    msg.point.x, msg.point.y, msg.point.z = _xyz(xyz, "point")
    return msg


def vector3_stamped(stamp: int, xyz, frame_id: str = topics.FRAME_GROUND) -> Vector3Stamped:
    """``geometry_msgs/Vector3Stamped`` of a (3,) vector at ``stamp`` [ns]."""
    msg = Vector3Stamped(header=make_header(stamp, frame_id))
    msg.vector.x, msg.vector.y, msg.vector.z = _xyz(xyz, "vector")
    return msg


def quaternion_stamped(stamp: int, xyzw, frame_id: str = topics.FRAME_GROUND) -> QuaternionStamped:
    """``geometry_msgs/QuaternionStamped`` of a (4,) quaternion (x, y, z, w), body → ground.

    The quaternion is not normalised here: a non-unit one must reach the controller as
    measured so that it can be rejected and counted.
    """
    q = np.asarray(xyzw, dtype=np.float64)
    if q.shape != (4,):
        raise ValueError(f"quaternion must have shape (4,), not {q.shape}")
    msg = QuaternionStamped(header=make_header(stamp, frame_id))
    o = msg.quaternion
    o.x, o.y, o.z, o.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return msg


def vector_from_msg(msg) -> np.ndarray:
    """(3,) float64 array of a PointStamped, Vector3Stamped, Point or Vector3."""
    v = msg.point if hasattr(msg, "point") else msg.vector if hasattr(msg, "vector") else msg
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def quaternion_from_msg(msg) -> np.ndarray:
    """(4,) float64 array (x, y, z, w) of a QuaternionStamped or Quaternion."""
    q = getattr(msg, "quaternion", msg)
    return np.array([q.x, q.y, q.z, q.w], dtype=np.float64)


# ------------------------------------------------------------------ measurement set


def measurement_to_msgs(m: MeasurementSet, frame_id: str = topics.FRAME_GROUND) -> dict[str, object]:
    """The five messages of a measurement set, keyed by topic in MEASUREMENT_TOPICS order,
    all with ``header.stamp`` = ``m.stamp_ns`` (the sample time)."""
    return _measurement_parts(m, frame_id, point_stamped, vector3_stamped, quaternion_stamped)


def measurement_from_msgs(msgs: Mapping[str, object]) -> MeasurementSet:
    """MeasurementSet from the five messages keyed by (relative) topic.

    Raises ValueError if a topic is missing or the stamps differ: a set is one sample.
    """
    missing = [t for t in topics.MEASUREMENT_TOPICS if t not in msgs]
    if missing:
        raise ValueError(f"measurement set is missing {', '.join(missing)}")
    stamps = {stamp_ns(msgs[t]) for t in topics.MEASUREMENT_TOPICS}
    if len(stamps) != 1:
        raise ValueError(f"measurement set has differing stamps {sorted(stamps)} [ns]")
    return MeasurementSet(
        stamp_ns=stamps.pop(),
        position=vector_from_msg(msgs[topics.POSITION]),
        velocity=vector_from_msg(msgs[topics.VELOCITY]),
        acceleration=vector_from_msg(msgs[topics.ACCELERATION]),
        apparent_wind=vector_from_msg(msgs[topics.APPARENT_WIND]),
        attitude=quaternion_from_msg(msgs[topics.ATTITUDE]),
    )


# ------------------------------------------------------------------ commands
def float64_msg(value: float) -> Float64:
    """``std_msgs/Float64`` (steering u [rad], power setting θ_p [rad], reel speed [m/s])."""
    return Float64(data=float(value))


def value_from_float64(msg: Float64) -> float:
    return float(msg.data)


# ------------------------------------------------------------------ reference, wind
def reference_to_msg(stamp: int, gamma_t) -> PointStamped:
    """Reference γ_t (unit sphere, ground frame) stamped with the stamp [ns] of the
    measurement set it answers."""
    return point_stamped(stamp, gamma_t)


def reference_from_msg(msg: PointStamped) -> tuple[int, np.ndarray]:
    """(stamp [ns], γ_t (3,))."""
    return stamp_ns(msg), vector_from_msg(msg)


def pose_stamped(stamp: int, xyz, xyzw, frame_id: str = topics.FRAME_GROUND) -> PoseStamped:
    """``geometry_msgs/PoseStamped`` of a position (3,) [m] and an orientation quaternion
    (x, y, z, w) (body → ``frame_id``, as RViz reads a pose) at ``stamp`` [ns]."""
    q = np.asarray(xyzw, dtype=np.float64)
    if q.shape != (4,):
        raise ValueError(f"quaternion must have shape (4,), not {q.shape}")
    msg = PoseStamped(header=make_header(stamp, frame_id))
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = _xyz(xyz, "position")
    o.x, o.y, o.z, o.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return msg


def path_to_msg(stamp: int, points, orientations=None, frame_id: str = topics.FRAME_GROUND) -> Path:
    """``nav_msgs/Path`` through ``points`` (n, 3), every pose stamped ``stamp`` [ns].

    ``orientations`` (n, 4) are quaternions (x, y, z, w); None: the identity for every pose.
    Raises ValueError on a wrong shape.
    """
    pts, quats = _path_arrays(points, orientations)
    header = make_header(stamp, frame_id)
    poses = []
    for x, y, z, qx, qy, qz, qw in np.column_stack((pts, quats)).tolist():
        pose = PoseStamped(header=header)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, z
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        poses.append(pose)
    return Path(header=header, poses=poses)


def path_from_msg(msg: Path) -> tuple[int, np.ndarray]:
    """(stamp [ns] of the path's header, its points (n, 3))."""
    pts = np.array([(p.pose.position.x, p.pose.position.y, p.pose.position.z) for p in msg.poses],
                   dtype=np.float64).reshape(-1, 3)
    return stamp_ns(msg), pts


def reference_path_to_msg(stamp: int, points, tangents) -> Path:
    """The reference curve γ_t (unit sphere, ground frame) as a ``nav_msgs/Path``: each pose
    at a point of the curve, its x axis along the tangent T_t there and its z axis radially
    out (γ_t), so a viewer's arrows point the way the curve is flown."""
    return path_to_msg(stamp, *curve_frames(points, tangents))


def wind_to_msg(stamp: int, wind) -> Vector3Stamped:
    """Wind velocity at the kite [m/s], ground frame, at sim time ``stamp`` [ns]."""
    return vector3_stamped(stamp, wind)


def wind_from_msg(msg: Vector3Stamped) -> tuple[int, np.ndarray]:
    """(stamp [ns], wind (3,) [m/s])."""
    return stamp_ns(msg), vector_from_msg(msg)


# ------------------------------------------------------------------ navigation inputs (kite-nav-adapter)
def odometry_to_msg(o):
    """nav_msgs/Odometry of a :class:`kite_msgs_py.navigation.Odometry` (pose and linear
    velocity; covariances and the angular twist zero)."""
    from nav_msgs.msg import Odometry as OdometryMsg

    msg = OdometryMsg()
    msg.header = make_header(o.stamp_ns, o.frame_id)
    msg.child_frame_id = o.child_frame_id
    p, q, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear
    p.x, p.y, p.z = _xyz(o.position, "position")
    q.x, q.y, q.z, q.w = (float(x) for x in o.orientation)
    v.x, v.y, v.z = _xyz(o.linear_velocity, "linear velocity")
    return msg


def odometry_from_msg(msg):
    """The :class:`kite_msgs_py.navigation.Odometry` of a nav_msgs/Odometry."""
    from .navigation import Odometry

    pose, twist = msg.pose.pose, msg.twist.twist
    q = pose.orientation
    return Odometry(stamp_ns(msg), msg.header.frame_id, vector_from_msg(pose.position), np.array([q.x, q.y, q.z, q.w]),
                    vector_from_msg(twist.linear), msg.child_frame_id)


def imu_to_msg(sample):
    """sensor_msgs/Imu of a :class:`kite_msgs_py.navigation.ImuSample` (no orientation:
    its covariance's first element is −1, REP 145's "no estimate")."""
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.header = make_header(sample.stamp_ns, sample.frame_id)
    msg.orientation_covariance[0] = -1.0
    w, a = msg.angular_velocity, msg.linear_acceleration
    w.x, w.y, w.z = _xyz(sample.angular_velocity, "angular velocity")
    a.x, a.y, a.z = _xyz(sample.specific_force, "specific force")
    return msg


def imu_from_msg(msg):
    """The :class:`kite_msgs_py.navigation.ImuSample` of a sensor_msgs/Imu. A vector whose
    covariance's first element is −1 is "no estimate" (sensor_msgs/Imu: a driver without an
    accelerometer or a gyro leaves it 0 and flags it so) and reads as NaN, which the adapter
    refuses with its reason ("specific force is not finite"), instead of flying the zeros: a
    missing accelerometer read as free fall."""
    from .navigation import ImuSample

    def field(vector, covariance):
        return np.full(3, np.nan) if covariance[0] == -1.0 else vector_from_msg(vector)

    return ImuSample(stamp_ns(msg), field(msg.angular_velocity, msg.angular_velocity_covariance),
                     field(msg.linear_acceleration, msg.linear_acceleration_covariance), msg.header.frame_id)


# ------------------------------------------------------------------ named scalars (JointState)
def scalars_to_msg(stamp: int, names: Sequence[str], values, frame_id: str = topics.FRAME_GROUND) -> JointState:
    """``sensor_msgs/JointState`` used as a stamped vector of named scalars: ``name[i]``
    labels ``position[i]``; ``velocity`` and ``effort`` stay empty."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(names) != v.size:
        raise ValueError(f"{len(names)} names for {v.size} values")
    return JointState(header=make_header(stamp, frame_id), name=list(names), position=v.tolist())


def scalars_from_msg(msg: JointState) -> tuple[int, dict[str, float]]:
    """(stamp [ns], {name: value}) of a named-scalar JointState."""
    return stamp_ns(msg), {n: float(p) for n, p in zip(msg.name, msg.position, strict=True)}


def tracking_to_msg(stamp: int, values: Mapping[str, float]) -> JointState:
    """Tracking telemetry (names from ``topics.TRACKING_NAMES``, in that order, then any
    extra names in the mapping's order) stamped with the measurement stamp [ns]."""
    names = _tracking_names(values)
    return scalars_to_msg(stamp, names, [values[n] for n in names])


def weights_to_msg(stamp: int, cx, cy, cz) -> JointState:
    """Estimator weights of the C_x, C_y, C_z networks (equal lengths n), named
    ``cx_0 … cz_{n-1}`` (``topics.weight_names(n)``)."""
    n, flat = _weight_vector(cx, cy, cz)
    return scalars_to_msg(stamp, topics.weight_names(n), flat)


def weights_from_msg(msg: JointState) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(stamp [ns], cx, cy, cz) from a weights JointState."""
    _, values = scalars_from_msg(msg)
    n = len(msg.name) // len(topics.WEIGHT_AXES)
    names = topics.weight_names(n)
    arr = np.array([values[k] for k in names], dtype=np.float64).reshape(len(topics.WEIGHT_AXES), n)
    return stamp_ns(msg), arr[0], arr[1], arr[2]


# ------------------------------------------------------------------ clock
def clock_msg(ns: int) -> Clock:
    """``rosgraph_msgs/Clock`` of sim time [ns]."""
    return Clock(clock=time_from_ns(ns))


def ns_from_clock(msg: Clock) -> int:
    return ns_from_time(msg.clock)


# ------------------------------------------------------------------ generic
def msg_to_dict(msg) -> dict:
    """Plain dict of any ROS message (nested messages → dicts, arrays → lists, a
    ``builtin_interfaces/Time`` → int ns), convenient for NumPy and JSON."""
    if isinstance(msg, Time):
        return ns_from_time(msg)  # type: ignore[return-value]
    out = {}
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            value = msg_to_dict(value)
        elif isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
            value = [msg_to_dict(v) if hasattr(v, "get_fields_and_field_types") else v for v in
                     (value.tolist() if hasattr(value, "tolist") else value)]
        out[name] = value
    return out
