"""NumPy ↔ ROS message conversions of the interface contract.

All conversions are exact: stamps are integer nanoseconds mapped to
``builtin_interfaces/Time`` (sec, nanosec) without floating point, and vectors are
copied as float64 values (bit-exact both ways). Every stamped message uses the frame id
``ground`` unless told otherwise.

This module imports the message classes (not rclpy itself); it needs no ``rclpy.init``.
"""

from __future__ import annotations

import functools
import struct as _struct
from collections.abc import Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, PoseStamped, QuaternionStamped, Vector3Stamped
from nav_msgs.msg import Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Header

from . import topics
from .frames import quaternion_from_matrix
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
    "curve_frames",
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
    "cdr_point_stamped",
    "cdr_vector3_stamped",
    "cdr_quaternion_stamped",
    "cdr_float64",
    "cdr_pose_stamped",
    "cdr_path",
    "cdr_reference_path",
    "cdr_clock",
    "cdr_scalars",
    "cdr_measurement",
    "cdr_tracking",
    "cdr_weights",
    "stamp_from_cdr",
    "clock_from_cdr",
    "vector_from_cdr",
    "quaternion_from_cdr",
    "frame_from_cdr",
    "float64_from_cdr",
    "measurement_from_cdr",
]

_NS_PER_S = 1_000_000_000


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
def _xyz(values, what: str) -> tuple[float, float, float]:
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{what} must have shape (3,), not {v.shape}")
    return float(v[0]), float(v[1]), float(v[2])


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
def _measurement_parts(m: MeasurementSet, frame_id: str, point, vector, quaternion) -> dict:
    # one place that maps MeasurementSet fields to topics, for messages and for CDR bytes
    t = m.stamp_ns
    return {
        topics.POSITION: point(t, m.position, frame_id),
        topics.VELOCITY: vector(t, m.velocity, frame_id),
        topics.ACCELERATION: vector(t, m.acceleration, frame_id),
        topics.APPARENT_WIND: vector(t, m.apparent_wind, frame_id),
        topics.ATTITUDE: quaternion(t, m.attitude, frame_id),
    }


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


def curve_frames(points, tangents) -> tuple[np.ndarray, np.ndarray]:
    """(points, quaternions) of poses on a curve on the sphere: x axis along the tangent, z
    axis radially out."""
    pts = np.asarray(points, dtype=np.float64)
    tan = np.asarray(tangents, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or tan.shape != pts.shape:
        raise ValueError(f"reference points and tangents must both have shape (n, 3), not {pts.shape} "
                         f"and {tan.shape}")
    quats = np.empty((pts.shape[0], 4))
    for i in range(pts.shape[0]):
        z = pts[i] / np.linalg.norm(pts[i])
        x = tan[i] - np.dot(tan[i], z) * z  # the tangent, made exactly perpendicular to z
        x /= np.linalg.norm(x)
        quats[i] = quaternion_from_matrix(np.column_stack((x, np.cross(z, x), z)))
    return pts, quats


def reference_path_to_msg(stamp: int, points, tangents) -> Path:
    """The reference curve γ_t (unit sphere, ground frame) as a ``nav_msgs/Path``: each pose
    at a point of the curve, its x axis along the tangent T_t there and its z axis radially
    out (γ_t), so a viewer's arrows point the way the curve is flown."""
    return path_to_msg(stamp, *curve_frames(points, tangents))


def cdr_reference_path(stamp: int, points, tangents) -> bytes:
    """CDR of ``reference_path_to_msg(stamp, points, tangents)`` (what kite-controller sends
    and the in-process runner records: the same bytes)."""
    return cdr_path(stamp, *curve_frames(points, tangents))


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
    """The :class:`kite_msgs_py.navigation.ImuSample` of a sensor_msgs/Imu."""
    from .navigation import ImuSample

    return ImuSample(stamp_ns(msg), vector_from_msg(msg.angular_velocity), vector_from_msg(msg.linear_acceleration),
                     msg.header.frame_id)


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


def _tracking_names(values: Mapping[str, float]) -> list[str]:
    names = [n for n in topics.TRACKING_NAMES if n in values]
    return names + [n for n in values if n not in topics.TRACKING_NAMES]


def weights_to_msg(stamp: int, cx, cy, cz) -> JointState:
    """Estimator weights of the C_x, C_y, C_z networks (equal lengths n), named
    ``cx_0 … cz_{n-1}`` (``topics.weight_names(n)``)."""
    n, flat = _weight_vector(cx, cy, cz)
    return scalars_to_msg(stamp, topics.weight_names(n), flat)


def _weight_vector(cx, cy, cz) -> tuple[int, np.ndarray]:
    arrays = [np.asarray(a, dtype=np.float64).reshape(-1) for a in (cx, cy, cz)]
    n = arrays[0].size
    if any(a.size != n for a in arrays):
        raise ValueError("cx, cy and cz must have the same length")
    return n, np.concatenate(arrays)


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


# ------------------------------------------------------------------ direct CDR encoding
# The in-process runner records the contract topics without building rclpy messages:
# building one and calling serialize_message costs ~30 µs, these ~2 µs. The bytes are
# the canonical little-endian CDR (zero padding, exact length) that a ROS subscription
# receives for the same message, so in-process and ROS bags hold the same bytes.
_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little endian, no options


def _pad(buf: bytearray, n: int) -> None:
    # CDR aligns relative to the end of the 4-byte encapsulation header
    buf.extend(b"\x00" * (-(len(buf) - 4) % n))


def _cdr_string(buf: bytearray, text: str) -> None:
    raw = text.encode()
    _pad(buf, 4)
    buf.extend(_struct.pack("<I", len(raw) + 1))
    buf.extend(raw)
    buf.append(0)


_STAMP = _struct.Struct("<iI")
_VEC3 = _struct.Struct("<3d")
_QUAT = _struct.Struct("<4d")


@functools.lru_cache(maxsize=64)
def _after_stamp(frame_id: str, names: tuple[str, ...] | None, align: int) -> bytes:
    """The constant bytes between the stamp and the payload: frame id (and, for a
    JointState, the name sequence), padded so the payload starts ``align``-aligned.
    Cached because frame ids and telemetry names never change in a run."""
    buf = bytearray(_ENCAPSULATION + b"\x00" * 8)
    _cdr_string(buf, frame_id)
    if names is not None:
        _pad(buf, 4)
        buf.extend(_struct.pack("<I", len(names)))
        for name in names:
            _cdr_string(buf, name)
    _pad(buf, align)
    return bytes(buf[12:])


def _stamp(stamp: int) -> bytes:
    sec, nanosec = divmod(int(stamp), _NS_PER_S)
    return _ENCAPSULATION + _STAMP.pack(sec, nanosec)


def cdr_point_stamped(stamp: int, xyz, frame_id: str = topics.FRAME_GROUND) -> bytes:
    """CDR of ``point_stamped(stamp, xyz, frame_id)``."""
    return _stamp(stamp) + _after_stamp(frame_id, None, 8) + _VEC3.pack(*_xyz(xyz, "point"))


def cdr_vector3_stamped(stamp: int, xyz, frame_id: str = topics.FRAME_GROUND) -> bytes:
    """CDR of ``vector3_stamped(stamp, xyz, frame_id)``."""
    return _stamp(stamp) + _after_stamp(frame_id, None, 8) + _VEC3.pack(*_xyz(xyz, "vector"))


def cdr_quaternion_stamped(stamp: int, xyzw, frame_id: str = topics.FRAME_GROUND) -> bytes:
    """CDR of ``quaternion_stamped(stamp, xyzw, frame_id)``."""
    q = np.asarray(xyzw, dtype=np.float64)
    if q.shape != (4,):
        raise ValueError(f"quaternion must have shape (4,), not {q.shape}")
    return _stamp(stamp) + _after_stamp(frame_id, None, 8) + _QUAT.pack(*q.tolist())


def _path_arrays(points, orientations) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"path points must have shape (n, 3), not {pts.shape}")
    if orientations is None:
        quats = np.zeros((pts.shape[0], 4))
        quats[:, 3] = 1.0
    else:
        quats = np.asarray(orientations, dtype=np.float64)
        if quats.shape != (pts.shape[0], 4):
            raise ValueError(f"path orientations must have shape ({pts.shape[0]}, 4), not {quats.shape}")
    return pts, quats


def cdr_pose_stamped(stamp: int, xyz, xyzw, frame_id: str = topics.FRAME_GROUND) -> bytes:
    """CDR of ``pose_stamped(stamp, xyz, xyzw, frame_id)``."""
    q = np.asarray(xyzw, dtype=np.float64)
    if q.shape != (4,):
        raise ValueError(f"quaternion must have shape (4,), not {q.shape}")
    return (_stamp(stamp) + _after_stamp(frame_id, None, 8) + _VEC3.pack(*_xyz(xyz, "position"))
            + _QUAT.pack(*q.tolist()))


def cdr_path(stamp: int, points, orientations=None, frame_id: str = topics.FRAME_GROUND) -> bytes:
    """CDR of ``path_to_msg(stamp, points, orientations, frame_id)``, built with NumPy: a
    300-pose path costs ~0.05 ms instead of the message objects' ~4.6 ms."""
    pts, quats = _path_arrays(points, orientations)
    n = pts.shape[0]
    sec, nanosec = divmod(int(stamp), _NS_PER_S)
    buf = bytearray(_ENCAPSULATION + _STAMP.pack(sec, nanosec))
    _cdr_string(buf, frame_id)
    _pad(buf, 4)
    buf.extend(_struct.pack("<I", n))
    start = len(buf)
    pose = bytearray(buf)  # one PoseStamped's header where the first one begins
    pose.extend(_STAMP.pack(sec, nanosec))
    _cdr_string(pose, frame_id)
    _pad(pose, 8)
    prefix = bytes(pose[start:])
    size = len(prefix) + 56  # 7 float64: position, orientation
    values = np.ascontiguousarray(np.column_stack((pts, quats)), dtype="<f8")
    if (start - 4) % 8 == 0 and size % 8 == 0:  # every pose has the same layout
        block = np.empty((n, size), dtype=np.uint8)
        block[:, :len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
        block[:, len(prefix):] = values.view(np.uint8).reshape(n, 56)
        return bytes(buf) + block.tobytes()
    for row in values.tolist():  # a frame id whose length shifts the alignment pose by pose
        _pad(buf, 4)
        buf.extend(_STAMP.pack(sec, nanosec))
        _cdr_string(buf, frame_id)
        _pad(buf, 8)
        buf.extend(_struct.pack("<7d", *row))
    return bytes(buf)


def cdr_float64(value: float) -> bytes:
    """CDR of ``float64_msg(value)``."""
    return _ENCAPSULATION + _struct.pack("<d", float(value))


def cdr_clock(ns: int) -> bytes:
    """CDR of ``clock_msg(ns)``."""
    return _stamp(ns)


def cdr_scalars(stamp: int, names: Sequence[str], values, frame_id: str = topics.FRAME_GROUND) -> bytes:
    """CDR of ``scalars_to_msg(stamp, names, values, frame_id)`` (a JointState)."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(names) != v.size:
        raise ValueError(f"{len(names)} names for {v.size} values")
    head = _stamp(stamp) + _after_stamp(frame_id, tuple(names), 4) + _struct.pack("<I", v.size)
    if v.size:
        head += b"\x00" * (-(len(head) - 4) % 8)
    tail = b"\x00" * (-(len(head) + 8 * v.size - 4) % 4) + b"\x00" * 8  # empty velocity, effort
    return head + v.astype("<f8").tobytes() + tail


def cdr_measurement(m: MeasurementSet, frame_id: str = topics.FRAME_GROUND) -> dict[str, bytes]:
    """CDR of ``measurement_to_msgs(m)``, keyed by topic in MEASUREMENT_TOPICS order."""
    return _measurement_parts(m, frame_id, cdr_point_stamped, cdr_vector3_stamped, cdr_quaternion_stamped)


def cdr_tracking(stamp: int, values: Mapping[str, float]) -> bytes:
    """CDR of ``tracking_to_msg(stamp, values)``."""
    names = _tracking_names(values)
    return cdr_scalars(stamp, names, [values[n] for n in names])


def cdr_weights(stamp: int, cx, cy, cz) -> bytes:
    """CDR of ``weights_to_msg(stamp, cx, cy, cz)``."""
    n, flat = _weight_vector(cx, cy, cz)
    return cdr_scalars(stamp, topics.weight_names(n), flat)


# ------------------------------------------------------------------ direct CDR decoding
# The inverses of the encoders above, for subscriptions taken raw (``raw=True``): rclpy
# needs 20 – 40 µs to deserialize a PointStamped into a message object, these ~2 µs.
# Plain CDR in either byte order is read (the encapsulation says which); any other
# encapsulation (XCDR2, ...) or a truncated message raises ValueError.
_LE, _BE = 0x01, 0x00


def _cdr_order(data) -> str:
    if len(data) < 4 or data[0] != 0 or data[1] not in (_LE, _BE):
        raise ValueError("not a plain CDR message (unknown encapsulation)")
    return "<" if data[1] == _LE else ">"


def _cdr_header(data) -> tuple[str, int, str, int]:
    """(byte order, stamp [ns], frame id, offset after the header) of a stamped message."""
    order = _cdr_order(data)
    try:
        sec, nanosec, n = _struct.unpack_from(order + "iII", data, 4)
        end = 16 + n
        if n < 1 or end > len(data) or data[end - 1] != 0:
            raise ValueError("bad frame id")
        frame = bytes(data[16: end - 1]).decode()
    except (_struct.error, UnicodeDecodeError) as exc:
        raise ValueError(f"truncated or malformed header ({exc})") from None
    return order, sec * _NS_PER_S + nanosec, frame, end


def _cdr_doubles(data, order: str, off: int, count: int) -> tuple[float, ...]:
    off += -(off - 4) % 8
    if off + 8 * count > len(data):
        raise ValueError("message ends before its values")
    return _struct.unpack_from(f"{order}{count}d", data, off)


def stamp_from_cdr(data) -> int:
    """``header.stamp`` [ns] of the CDR bytes of any stamped message (header first)."""
    order = _cdr_order(data)
    try:
        sec, nanosec = _struct.unpack_from(order + "iI", data, 4)
    except _struct.error as exc:
        raise ValueError(f"truncated header ({exc})") from None
    return sec * _NS_PER_S + nanosec


def clock_from_cdr(data) -> int:
    """The time [ns] of a ``rosgraph_msgs/Clock``'s CDR bytes (its only field is the stamp);
    the inverse of :func:`cdr_clock`."""
    return stamp_from_cdr(data)


def vector_from_cdr(data) -> tuple[int, np.ndarray]:
    """(stamp [ns], (3,) float64) of a PointStamped's or Vector3Stamped's CDR bytes;
    the inverse of :func:`cdr_point_stamped` / :func:`cdr_vector3_stamped` (any frame id)."""
    order, stamp, _, off = _cdr_header(data)
    return stamp, np.array(_cdr_doubles(data, order, off, 3), dtype=np.float64)


def quaternion_from_cdr(data) -> tuple[int, np.ndarray]:
    """(stamp [ns], (4,) float64 x, y, z, w) of a QuaternionStamped's CDR bytes."""
    order, stamp, _, off = _cdr_header(data)
    return stamp, np.array(_cdr_doubles(data, order, off, 4), dtype=np.float64)


def frame_from_cdr(data) -> str:
    """``header.frame_id`` of the CDR bytes of any stamped message."""
    return _cdr_header(data)[2]


def float64_from_cdr(data) -> float:
    """The value of a std_msgs/Float64's CDR bytes (the inverse of :func:`cdr_float64`)."""
    order = _cdr_order(data)
    try:
        return _struct.unpack_from(order + "d", data, 4)[0]
    except _struct.error as exc:
        raise ValueError(f"truncated Float64 ({exc})") from None


def measurement_from_cdr(parts: Mapping[str, bytes]) -> MeasurementSet:
    """MeasurementSet from the CDR bytes of the five messages keyed by (relative) topic;
    the inverse of :func:`cdr_measurement` and the raw counterpart of
    :func:`measurement_from_msgs` (same ValueErrors for a missing topic or differing stamps)."""
    missing = [t for t in topics.MEASUREMENT_TOPICS if t not in parts]
    if missing:
        raise ValueError(f"measurement set is missing {', '.join(missing)}")
    decoded = {t: (quaternion_from_cdr if t == topics.ATTITUDE else vector_from_cdr)(parts[t])
               for t in topics.MEASUREMENT_TOPICS}
    stamps = {s for s, _ in decoded.values()}
    if len(stamps) != 1:
        raise ValueError(f"measurement set has differing stamps {sorted(stamps)} [ns]")
    return MeasurementSet(
        stamp_ns=stamps.pop(),
        position=decoded[topics.POSITION][1],
        velocity=decoded[topics.VELOCITY][1],
        acceleration=decoded[topics.ACCELERATION][1],
        apparent_wind=decoded[topics.APPARENT_WIND][1],
        attitude=decoded[topics.ATTITUDE][1],
    )
