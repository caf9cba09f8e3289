"""The CDR decoders of ``kite_msgs_py.conversions`` (``*_from_cdr``): exact inverses of the
encoders, the same values as rclpy's deserialization, also of rclpy-serialized bytes (what a
raw subscription receives; rclpy leaves its alignment padding uninitialised, so bytes are
compared outside the padding only), both byte orders, and a ValueError (never a wrong
value) for anything else."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from kite_msgs_py import conversions as cv  # noqa: E402
from kite_msgs_py import topics  # noqa: E402
from kite_msgs_py.measurement import MeasurementSet  # noqa: E402

STAMPS = [0, 1, 999_999_999, 1_000_000_000, 123_456_789_012_345, -1, -1_500_000_000]
VALUES = [(0.0, -0.0, 1.0), (1e-300, -1e300, math.pi), (math.nan, math.inf, -math.inf)]


def _like_rclpy(ours: bytes, msg) -> bytes:
    """rclpy's serialization of ``msg``, checked equal to ``ours`` outside the zero padding."""
    theirs = serialize_message(msg)
    assert len(theirs) == len(ours)
    assert all(a == b or a == 0 for a, b in zip(ours, theirs))
    return theirs


def _same(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


@pytest.mark.parametrize("stamp", STAMPS)
@pytest.mark.parametrize("xyz", VALUES)
def test_vectors_round_trip_and_match_rclpy(stamp, xyz):
    for enc, msg_of, cls in ((cv.cdr_point_stamped, cv.point_stamped, PointStamped),
                             (cv.cdr_vector3_stamped, cv.vector3_stamped, Vector3Stamped)):
        data = enc(stamp, xyz)
        theirs = _like_rclpy(data, msg_of(stamp, xyz))  # the bytes a raw subscription receives
        for raw in (data, theirs):
            got_stamp, got = cv.vector_from_cdr(raw)
            assert got_stamp == stamp == cv.stamp_from_cdr(raw)
            assert got.dtype == np.float64 and _same(got, xyz)
            assert _same(got, cv.vector_from_msg(deserialize_message(raw, cls)))
            assert cv.frame_from_cdr(raw) == topics.FRAME_GROUND


@pytest.mark.parametrize("stamp", STAMPS)
def test_quaternion_and_float64_round_trip(stamp):
    q = (0.1, -0.2, 0.3, math.sqrt(1 - 0.14))
    data = cv.cdr_quaternion_stamped(stamp, q)
    theirs = _like_rclpy(data, cv.quaternion_stamped(stamp, q))
    for raw in (data, theirs):
        got_stamp, got = cv.quaternion_from_cdr(raw)
        assert got_stamp == stamp and _same(got, q)
        assert _same(got, cv.quaternion_from_msg(deserialize_message(raw, QuaternionStamped)))
    for value in (0.0, -0.0, 0.015, -1e-308, math.inf, math.nan):
        raw = cv.cdr_float64(value)
        assert raw == serialize_message(cv.float64_msg(value))
        assert _same(cv.float64_from_cdr(raw), value)
        assert _same(cv.float64_from_cdr(raw), deserialize_message(raw, Float64).data)


@pytest.mark.parametrize("frame", ["", "g", "ground", "kite1/ground_frame", "äöü"])
def test_any_frame_id_length(frame):
    for pad in range(9):  # every alignment of the payload after the string
        name = frame + "x" * pad
        data = cv.cdr_point_stamped(7, (1.0, 2.0, 3.0), frame_id=name)
        theirs = _like_rclpy(data, cv.point_stamped(7, (1.0, 2.0, 3.0), frame_id=name))
        assert cv.vector_from_cdr(data)[1].tolist() == cv.vector_from_cdr(theirs)[1].tolist() == [1.0, 2.0, 3.0]
        assert cv.frame_from_cdr(data) == name
        qd = cv.cdr_quaternion_stamped(7, (0.0, 0.0, 0.0, 1.0), frame_id=name)
        assert cv.quaternion_from_cdr(qd)[1].tolist() == [0.0, 0.0, 0.0, 1.0]


def _big_endian_point(stamp: int, xyz, frame: str = "ground") -> bytes:
    sec, nsec = divmod(stamp, 1_000_000_000)
    raw = frame.encode() + b"\x00"
    buf = bytearray(b"\x00\x00\x00\x00" + struct.pack(">iII", sec, nsec, len(raw)) + raw)
    buf.extend(b"\x00" * (-(len(buf) - 4) % 8))
    return bytes(buf + struct.pack(">3d", *xyz))


def test_big_endian_cdr_is_read():
    data = _big_endian_point(3_000_000_123, (1.5, -2.5, 1e-9))
    assert cv.vector_from_cdr(data)[0] == 3_000_000_123
    assert cv.vector_from_cdr(data)[1].tolist() == [1.5, -2.5, 1e-9]
    assert cv.float64_from_cdr(b"\x00\x00\x00\x00" + struct.pack(">d", 0.25)) == 0.25


@pytest.mark.parametrize("bad", [
    b"",
    b"\x00\x01",
    b"\x00\x07\x00\x00" + bytes(40),  # XCDR2: not decoded here
    b"\x01\x01\x00\x00" + bytes(40),
])
def test_unknown_or_short_data_raises_value_error(bad):
    for dec in (cv.vector_from_cdr, cv.quaternion_from_cdr, cv.stamp_from_cdr, cv.float64_from_cdr):
        with pytest.raises(ValueError):
            dec(bad)


def test_truncated_messages_raise_value_error():
    data = cv.cdr_point_stamped(5, (1.0, 2.0, 3.0))
    for n in range(len(data)):
        with pytest.raises(ValueError):
            cv.vector_from_cdr(data[:n])
    q = cv.cdr_quaternion_stamped(5, (0.0, 0.0, 0.0, 1.0))
    with pytest.raises(ValueError):
        cv.quaternion_from_cdr(q[:-1])
    broken = bytearray(data)
    broken[12:16] = struct.pack("<I", 10_000)  # frame id longer than the message
    with pytest.raises(ValueError):
        cv.vector_from_cdr(bytes(broken))


def _set(stamp: int) -> MeasurementSet:
    return MeasurementSet(stamp, np.array([100.0, 20.0, 150.0]), np.array([-3.0, 20.0, 1.0]),
                          np.array([0.5, -1.0, 9.81]), np.array([13.0, -20.0, -1.0]),
                          np.array([0.0, 0.0, 0.6, 0.8]))


def test_measurement_set_round_trip():
    m = _set(4_200_000_000)
    back = cv.measurement_from_cdr(cv.cdr_measurement(m))
    ref = cv.measurement_from_msgs(cv.measurement_to_msgs(m))
    for got in (back, ref):
        assert got.stamp_ns == m.stamp_ns
        for field in ("position", "velocity", "acceleration", "apparent_wind", "attitude"):
            assert getattr(got, field).tolist() == getattr(m, field).tolist()


def test_measurement_set_refuses_what_measurement_from_msgs_refuses():
    parts = cv.cdr_measurement(_set(100))
    with pytest.raises(ValueError, match="missing"):
        cv.measurement_from_cdr({t: v for t, v in parts.items() if t != topics.ATTITUDE})
    mixed = dict(parts)
    mixed[topics.VELOCITY] = cv.cdr_measurement(_set(200))[topics.VELOCITY]
    with pytest.raises(ValueError, match="differing stamps"):
        cv.measurement_from_cdr(mixed)


@pytest.mark.parametrize("stamp, delta", [(0, 1_798_091_102_546_336_979), (3_900_000_000, 1_798_091_102_999_999_999),
                                          (123_456_789, -123_456_789)])
def test_restamped_moves_only_the_stamp_and_back_exactly(stamp, delta):
    """kite-clock-bridge's map: the header stamp moves by delta [ns] (seconds carried), every other
    byte stays, and moved back it is the message it was, byte for byte."""
    from kite_msgs_py.cdr import restamped, stamp_from_cdr

    data = cv.cdr_vector3_stamped(stamp, np.array([1.5, -2.0, 3.25]))
    moved = restamped(data, delta)
    assert stamp_from_cdr(moved) == stamp + delta and moved[12:] == data[12:] and moved[:4] == data[:4]
    assert restamped(moved, -delta) == data
    assert stamp_from_cdr(restamped(data, -stamp - 1)) == 0  # never below 0
    # in the message's own byte order (a big-endian driver's part was written little-endian)
    big = _big_endian_point(stamp, (1.5, -2.0, 3.25))
    moved = restamped(big, delta)
    assert cv.vector_from_cdr(moved)[0] == stamp + delta and moved[12:] == big[12:] and restamped(moved, -delta) == big


def _joint_states():
    from sensor_msgs.msg import JointState

    full = JointState()
    full.header = cv.make_header(-1_500_000_000, "odd frame")
    full.name, full.position, full.velocity, full.effort = ["a", "bc", "déf"], [1.0, -0.0, 1e300], [3.0], [4.0, 5.0]
    return [cv.tracking_to_msg(123_456_789_012, {"tracking_error": 0.01, "turning_angle": -1.5, "mu": math.nan}),
            cv.scalars_to_msg(9, [], []), full]


def _diagnostic_array():
    from kite_msgs_py import diagnostics as dg

    return dg.array(1_000_000_007, [dg.status("controller", "WARN", "slow", {"sets": 3, "x": 0.5}),
                                    dg.status("plant", 0, "", {}), dg.status("odd", 7, "?", {"k": "v", "": ""})])


def _both_orders(data: bytes, msgtype: str) -> list[bytes]:
    """``data`` and the same message in big-endian CDR (rosbags' serializer)."""
    from kite_msgs_py.bag import _typestore

    store = _typestore()
    return [data, store.serialize_cdr(store.deserialize_cdr(data, msgtype), msgtype, little_endian=False)]


def test_joint_states_and_diagnostics_decode_as_rclpy_deserializes_them():
    from kite_msgs_py import diagnostics as dg
    from kite_msgs_py.bag import serialize

    from kite_sim.nodes import names_block, read_joint_state

    for msg in _joint_states():
        for data in _both_orders(serialize(msg), "sensor_msgs/msg/JointState"):
            stamp, values = cv.scalars_from_cdr(data)
            want_stamp, want = cv.scalars_from_msg(deserialize_message(serialize(msg), type(msg)))
            assert stamp == want_stamp and list(values) == list(want) and _same(list(values.values()), list(want.values()))
            got = cv.joint_state_from_cdr(data)
            assert got[1] == tuple(msg.name)
            for array, field in zip(got[2:], (msg.position, msg.velocity, msg.effort)):
                assert _same(array, list(field))
    # the lockstep's reader: little-endian only, the known names' fast path the same as decoding them
    names = topics.SIM_ACK_NAMES
    data = cv.cdr_scalars(7, names, np.arange(float(len(names))))
    fast, slow = read_joint_state(data, names_block(names)), read_joint_state(data)
    assert fast[:2] == slow[:2] == (7, names) and all(np.array_equal(a, b) for a, b in zip(fast[2:], slow[2:]))
    with pytest.raises(ValueError, match="not little-endian"):
        read_joint_state(_both_orders(data, "sensor_msgs/msg/JointState")[1])
    w = cv.weights_to_msg(5, np.arange(21.0), -np.arange(21.0), np.full(21, math.pi))
    for data in _both_orders(serialize(w), "sensor_msgs/msg/JointState"):
        got, want = cv.weights_from_cdr(data), cv.weights_from_msg(w)
        assert got[0] == want[0] and all(np.array_equal(a, b) for a, b in zip(got[1:], want[1:]))
    arr = _diagnostic_array()
    for data in _both_orders(serialize(arr), "diagnostic_msgs/msg/DiagnosticArray"):
        stamp, statuses = cv.diagnostics_from_cdr(data)
        assert stamp == dg.array_stamp_ns(arr)
        assert statuses == [dg.status_to_dict(s) for s in arr.status]
    assert statuses[2]["level"] == "b'\\x07'"  # an unknown level, as status_to_dict shows it


def test_cut_or_foreign_joint_states_and_diagnostics_raise_value_error():
    from kite_msgs_py.bag import serialize

    for data, dec in [(serialize(m), cv.scalars_from_cdr) for m in _joint_states()] + \
            [(serialize(_diagnostic_array()), cv.diagnostics_from_cdr)]:
        for n in range(len(data)):
            with pytest.raises(ValueError):
                dec(data[:n])
    from sensor_msgs.msg import JointState

    short = JointState(name=["a", "b"], position=[1.0])
    with pytest.raises(ValueError, match="2 names but 1 positions"):
        cv.scalars_from_cdr(serialize(short))
    with pytest.raises(ValueError, match="not the weights"):
        cv.weights_from_cdr(cv.cdr_tracking(5, {"tracking_error": 0.1, "mu": 0.2, "turning_angle": 0.3}))
    huge = bytearray(cv.cdr_scalars(7, ["a"], [1.0]))
    assert huge[24:28] == struct.pack("<I", 1)  # after the frame id "ground" and its padding
    huge[24:28] = struct.pack("<I", 2**31)  # a name sequence longer than the message
    with pytest.raises(ValueError):
        cv.scalars_from_cdr(bytes(huge))


def test_strings_are_read_as_rclpy_reads_them_to_the_first_nul_and_not_utf8_replaced():
    from diagnostic_msgs.msg import DiagnosticArray

    from kite_msgs_py import diagnostics as dg
    from kite_msgs_py.bag import serialize

    data = bytearray(cv.cdr_point_stamped(5, (1.0, 2.0, 3.0), frame_id="ground"))
    for raw in (b"gr\xb0und", b"ab\x00def"):  # a Latin-1 byte; an embedded NUL
        data[16:22] = raw
        want = deserialize_message(bytes(data), PointStamped).header.frame_id
        assert cv.frame_from_cdr(bytes(data)) == want and cv.vector_from_cdr(bytes(data))[1].tolist() == [1.0, 2.0, 3.0]
    arr = dg.array(7, [dg.status("pod", "OK", "temperature in \u00b0C", {"unit": "\u00b0C"})])
    raw = serialize(arr).replace("\u00b0C".encode(), b"\xb0C ")  # a driver writing Latin-1: same length
    want = [dg.status_to_dict(st) for st in deserialize_message(raw, DiagnosticArray).status]
    assert cv.diagnostics_from_cdr(raw)[1] == want and "\ufffd" in want[0]["message"]


def test_a_path_cut_short_anywhere_is_refused():
    """The read-through: a Path cut inside its last pose's orientation decoded without error."""
    import numpy as np

    from kite_msgs_py import cdr

    data = cdr.cdr_path(7, np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    assert cdr.path_points_from_cdr(data)[0] == 7
    for cut in range(4, len(data)):
        with pytest.raises(ValueError):
            cdr.path_points_from_cdr(data[:cut])


def test_a_float64_multi_array_is_read_as_rclpy_wrote_it_with_or_without_a_layout():
    """kite-plant reads kite-actuator-bridge's Float64MultiArray (the ros2_control input) when the
    kite's computer is in the loop: its values exactly, past any layout's dimensions."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from kite_msgs_py.cdr import cdr_float64_multi_array, float64_multi_array_from_cdr

    m = Float64MultiArray()
    m.data = [0.1 - 2.0 * 0.0123, 7.0]
    m.layout.dim = [MultiArrayDimension(label="steering", size=2, stride=2),
                    MultiArrayDimension(label="x", size=1, stride=1)]
    m.layout.data_offset = 3
    assert float64_multi_array_from_cdr(serialize_message(m)) == (0.1 - 2.0 * 0.0123, 7.0)
    m = Float64MultiArray()
    m.data = [-0.015]
    assert float64_multi_array_from_cdr(serialize_message(m)) == (-0.015,)
    assert float64_multi_array_from_cdr(cdr_float64_multi_array([0.25, -1.0])) == (0.25, -1.0)
    assert float64_multi_array_from_cdr(cdr_float64_multi_array([])) == ()
    with pytest.raises(ValueError, match="ends before its values"):
        float64_multi_array_from_cdr(cdr_float64_multi_array([1.0])[:-3])

