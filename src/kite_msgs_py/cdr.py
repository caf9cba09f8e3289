"""Contract messages as CDR bytes, and back, without the ROS message packages.

The in-process runner records the contract topics with these, the nodes take raw
subscriptions with the decoders, and neither needs rclpy or a message class: a flight
in-process, with its bag, runs where ROS 2 is not installed. The bytes are the canonical
little-endian CDR that a ROS subscription receives for the message that
:mod:`kite_msgs_py.conversions` builds from the same values (tests/test_cdr_decoders.py).
Stamps are integer nanoseconds, split into (sec, nanosec) without floating point.
"""

from __future__ import annotations

import functools
import struct as _struct
from collections.abc import Mapping, Sequence

import numpy as np

from . import topics
from .frames import quaternion_from_matrix
from .measurement import MeasurementSet

__all__ = [
    "joint_state_from_cdr",
    "scalars_from_cdr",
    "weights_from_cdr",
    "diagnostics_from_cdr",
    "cdr_point_stamped",
    "cdr_vector3_stamped",
    "cdr_quaternion_stamped",
    "cdr_pose_stamped",
    "cdr_path",
    "cdr_float64",
    "cdr_float64_multi_array",
    "cdr_clock",
    "cdr_scalars",
    "cdr_measurement",
    "cdr_tracking",
    "cdr_weights",
    "stamp_from_cdr",
    "restamped",
    "clock_from_cdr",
    "vector_from_cdr",
    "quaternion_from_cdr",
    "frame_from_cdr",
    "float64_from_cdr",
    "float64_multi_array_from_cdr",
    "measurement_from_cdr",
    "curve_frames",
    "cdr_reference_path",
]

_NS_PER_S = 1_000_000_000


def _xyz(values, what: str) -> tuple[float, float, float]:
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{what} must have shape (3,), not {v.shape}")
    return float(v[0]), float(v[1]), float(v[2])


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


def cdr_reference_path(stamp: int, points, tangents) -> bytes:
    """CDR of ``reference_path_to_msg(stamp, points, tangents)`` (what kite-controller sends
    and the in-process runner records: the same bytes)."""
    return cdr_path(stamp, *curve_frames(points, tangents))


def _tracking_names(values: Mapping[str, float]) -> list[str]:
    names = [n for n in topics.TRACKING_NAMES if n in values]
    return names + [n for n in values if n not in topics.TRACKING_NAMES]


def _weight_vector(cx, cy, cz) -> tuple[int, np.ndarray]:
    arrays = [np.asarray(a, dtype=np.float64).reshape(-1) for a in (cx, cy, cz)]
    n = arrays[0].size
    if any(a.size != n for a in arrays):
        raise ValueError("cx, cy and cz must have the same length")
    return n, np.concatenate(arrays)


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


def cdr_float64_multi_array(values) -> bytes:
    """CDR of std_msgs/Float64MultiArray with an empty layout and ``values`` (what
    kite-actuator-bridge sends; the alignment padding before the doubles zero, where rclpy's
    serializer leaves whatever the buffer held, so compare decoded, not bytes)."""
    values = [float(v) for v in values]
    head = _ENCAPSULATION + _struct.pack("<III", 0, 0, len(values))  # dim[], data_offset, data[] count
    return head + (b"\0\0\0\0" + _struct.pack(f"<{len(values)}d", *values) if values else b"")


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
        frame = bytes(data[16: end - 1]).split(b"\x00", 1)[0].decode(errors="replace")  # as rclpy reads it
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


def restamped(data, delta_ns: int) -> bytes:
    """The CDR bytes of a stamped message with ``header.stamp`` moved by ``delta_ns`` [ns], not
    below 0, in the message's own byte order (kite-clock-bridge's map between the sim graph's
    time and the wall clock). The rest of the message is untouched, so a stamp moved there and
    back is the one it was."""
    order = _cdr_order(data)
    stamp = max(0, stamp_from_cdr(data) + int(delta_ns))
    out = bytearray(data)
    _struct.pack_into(order + "iI", out, 4, *divmod(stamp, _NS_PER_S))
    return bytes(out)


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


def float64_multi_array_from_cdr(data) -> tuple[float, ...]:
    """The values of a std_msgs/Float64MultiArray's CDR bytes (the inverse of
    :func:`cdr_float64_multi_array`; a layout's dimensions are read past, not used)."""
    order = _cdr_order(data)
    dims, off = _cdr_count(data, order, 4, "layout's dimensions")
    for _ in range(dims):  # MultiArrayDimension: label, size, stride
        _, off = _cdr_text(data, order, off, "dimension's label")
        off += -(off - 4) % 4 + 8
    off += -(off - 4) % 4 + 4  # data_offset
    count, off = _cdr_count(data, order, off, "values")
    return _cdr_doubles(data, order, off, count) if count else ()


def _cdr_count(data, order: str, off: int, what: str) -> tuple[int, int]:
    """(a sequence's length, offset after it): a uint32 at the next 4-aligned offset."""
    off += -(off - 4) % 4
    try:
        (n,) = _struct.unpack_from(order + "I", data, off)
    except _struct.error as exc:
        raise ValueError(f"message ends before the {what} ({exc})") from None
    if n > len(data):  # more elements than bytes: not a sequence of this message
        raise ValueError(f"{what} of {n} elements in a message of {len(data)} bytes")
    return n, off + 4


def _cdr_text(data, order: str, off: int, what: str) -> tuple[str, int]:
    """(a CDR string, offset after it): length (with its NUL) at the next 4-aligned offset."""
    n, off = _cdr_count(data, order, off, what)
    end = off + n
    if n < 1 or end > len(data) or data[end - 1] != 0:
        raise ValueError(f"bad {what}")
    # as rclpy reads it: up to the first NUL, bytes that are not UTF-8 replaced (a driver's
    # Latin-1 "°C" in a status must not lose the whole message)
    return bytes(data[off: end - 1]).split(b"\x00", 1)[0].decode(errors="replace"), end


_FLOAT64 = {"<": np.dtype("<f8"), ">": np.dtype(">f8")}


def path_points_from_cdr(data) -> tuple[int, np.ndarray]:
    """(stamp [ns], (n, 3) positions) of a nav_msgs/Path's CDR bytes (the poses' orientations
    and frames are not kept); ValueError when the bytes are no such message."""
    order = _cdr_order(data)
    try:
        sec, nanosec = _struct.unpack_from(order + "iI", data, 4)
    except _struct.error as exc:
        raise ValueError(f"truncated Path ({exc})") from None
    _, off = _cdr_text(data, order, 12, "frame_id")
    n, off = _cdr_count(data, order, off, "poses")
    points = np.empty((n, 3))
    for i in range(n):
        off += -(off - 4) % 4 + 8  # the pose's stamp
        _, off = _cdr_text(data, order, off, "pose frame_id")
        off += -(off - 4) % 8
        try:
            points[i] = _struct.unpack_from(order + "3d", data, off)
        except _struct.error as exc:
            raise ValueError(f"truncated Path ({exc})") from None
        off += 56  # position and orientation
    if off > len(data):  # cut off inside the last pose's orientation
        raise ValueError(f"truncated Path ({len(data)} bytes, {off} needed)")
    return sec * _NS_PER_S + nanosec, points


def joint_state_from_cdr(data, known_names: tuple[bytes, tuple[str, ...]] | None = None):
    """(stamp [ns], names, position, velocity, effort) of a sensor_msgs/JointState's CDR bytes,
    the three sequences as float64 arrays (views of ``data``).

    ``known_names`` = (the CDR bytes of a name sequence as it follows the header, those names)
    skips decoding the names when the message carries exactly those bytes (the lockstep's own
    topics: ``kite_sim.nodes.names_block``). ValueError when the message is truncated or
    malformed."""
    order, stamp, _, off = _cdr_header(data)
    off += -(off - 4) % 4
    if known_names is not None and bytes(data).startswith(known_names[0], off):
        names = known_names[1]
        off += len(known_names[0])
    else:
        count, off = _cdr_count(data, order, off, "name sequence")
        decoded = []
        for _ in range(count):
            name, off = _cdr_text(data, order, off, "joint name")
            decoded.append(name)
        names = tuple(decoded)
    arrays = []
    for what in ("position", "velocity", "effort"):
        n, off = _cdr_count(data, order, off, f"{what} sequence")
        if n:
            off += -(off - 4) % 8
            if off + 8 * n > len(data):
                raise ValueError(f"message ends before its {what} values")
            arrays.append(np.frombuffer(data, dtype=_FLOAT64[order], count=n, offset=off))
            off += 8 * n
        else:
            arrays.append(np.empty(0))
    return stamp, names, arrays[0], arrays[1], arrays[2]


def scalars_from_cdr(data) -> tuple[int, dict[str, float]]:
    """(stamp [ns], {name: value}) of a named-scalar JointState's CDR bytes (names and
    positions; velocity and effort only read past, :func:`joint_state_from_cdr`): the inverse
    of :func:`cdr_scalars` and the raw counterpart of ``conversions.scalars_from_msg``.
    ValueError when the message is truncated or malformed, or names and positions differ in
    number."""
    stamp, names, position, _, _ = joint_state_from_cdr(data)
    if len(names) != position.size:
        raise ValueError(f"{len(names)} names but {position.size} positions")
    return stamp, dict(zip(names, position.tolist()))


def weights_from_cdr(data) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(stamp [ns], cx, cy, cz) of a weights JointState's CDR bytes (names
    ``topics.weight_names(n)``): the inverse of :func:`cdr_weights`. ValueError when its names
    are not those of n weights per network."""
    stamp, values = scalars_from_cdr(data)
    n = len(values) // len(topics.WEIGHT_AXES)
    names = topics.weight_names(n)
    if len(values) != len(names) or any(k not in values for k in names):
        raise ValueError(f"not the weights of {len(topics.WEIGHT_AXES)} networks: {list(values)[:3]}...")
    arr = np.array([values[k] for k in names], dtype=np.float64).reshape(len(topics.WEIGHT_AXES), n)
    return stamp, arr[0], arr[1], arr[2]


#: diagnostic_msgs/DiagnosticStatus levels by their byte (the message's constants)
_LEVEL_NAMES = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def diagnostics_from_cdr(data) -> tuple[int, list[dict]]:
    """(stamp [ns], statuses) of a diagnostic_msgs/DiagnosticArray's CDR bytes, each status
    as ``diagnostics.status_to_dict`` renders a message: ``{"level": "ERROR", "name": ...,
    "message": ..., "hardware_id": ..., "values": {key: value}}`` (an unknown level as the
    repr of its byte).
    ValueError when the message is truncated or malformed."""
    order, stamp, _, off = _cdr_header(data)
    count, off = _cdr_count(data, order, off, "status sequence")
    statuses = []
    for _ in range(count):
        if off >= len(data):
            raise ValueError("message ends before a status")
        level = data[off]
        name, off = _cdr_text(data, order, off + 1, "status name")
        message, off = _cdr_text(data, order, off, "status message")
        hardware_id, off = _cdr_text(data, order, off, "hardware id")
        pairs, off = _cdr_count(data, order, off, "value sequence")
        values = {}
        for _ in range(pairs):
            key, off = _cdr_text(data, order, off, "key")
            values[key], off = _cdr_text(data, order, off, "value")
        statuses.append({"level": _LEVEL_NAMES.get(level, repr(bytes([level]))), "name": name,
                         "message": message, "hardware_id": hardware_id, "values": values})
    return stamp, statuses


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
