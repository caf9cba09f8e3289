"""NumPy ↔ message conversions are exact (stamps to the ns, floats bit for bit)."""

import numpy as np
import pytest

pytest.importorskip("rclpy")  # the messages and their serialization are ROS 2's
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from kite_msgs_py import conversions as c  # noqa: E402
from kite_msgs_py import diagnostics, topics  # noqa: E402
from kite_msgs_py.measurement import MeasurementSet  # noqa: E402

# Values chosen to catch any float round trip: subnormal, signed zero, huge, not-so-round.
AWKWARD = np.array([5e-324, -0.0, 1.7976931348623157e308, 0.1, -1 / 3, np.nextafter(1.0, 2.0)])
STAMPS = [0, 1, 999_999_999, 1_000_000_000, 123_456_789_012_345, -1, -1_500_000_001, 2**31 * 10**9 - 1]


def bits(a):
    return np.asarray(a, dtype=np.float64).view(np.uint64).tolist()


def roundtrip(msg):
    return deserialize_message(serialize_message(msg), type(msg))


@pytest.mark.parametrize("ns", STAMPS)
def test_stamp_exact(ns):
    t = c.time_from_ns(ns)
    assert 0 <= t.nanosec < 1_000_000_000
    assert c.ns_from_time(t) == ns
    assert c.ns_from_time(roundtrip(c.clock_msg(ns)).clock) == ns


def make_set(rng, stamp):
    return MeasurementSet(
        stamp_ns=stamp,
        position=rng.normal(size=3) * 100,
        velocity=AWKWARD[:3].copy(),
        acceleration=AWKWARD[3:].copy(),
        apparent_wind=rng.normal(size=3),
        attitude=np.array([0.1, -0.2, 0.3, np.nan]),  # non-unit/NaN must pass unchanged
    )


@pytest.mark.parametrize("stamp", STAMPS)
def test_measurement_set_roundtrip_bit_exact(stamp):
    m = make_set(np.random.default_rng(stamp & 0xFFFF), stamp)
    msgs = c.measurement_to_msgs(m)
    assert tuple(msgs) == topics.MEASUREMENT_TOPICS
    for t, msg in msgs.items():
        assert type(msg).__name__ == topics.TYPES[t].split("/")[-1]
        assert msg.header.frame_id == "ground"
        assert c.stamp_ns(msg) == stamp
    back = c.measurement_from_msgs({t: roundtrip(msg) for t, msg in msgs.items()})
    assert back.stamp_ns == stamp
    for field in ("position", "velocity", "acceleration", "apparent_wind", "attitude"):
        assert bits(getattr(back, field)) == bits(getattr(m, field)), field


def test_measurement_set_rejects_mixed_stamps_and_missing_parts():
    m = make_set(np.random.default_rng(0), 10)
    msgs = c.measurement_to_msgs(m)
    msgs[topics.ATTITUDE] = c.quaternion_stamped(11, [0, 0, 0, 1])
    with pytest.raises(ValueError, match="differing stamps"):
        c.measurement_from_msgs(msgs)
    del msgs[topics.VELOCITY]
    with pytest.raises(ValueError, match="missing kite/velocity"):
        c.measurement_from_msgs(msgs)
    with pytest.raises(ValueError):
        c.point_stamped(0, [1.0, 2.0])


def test_commands_reference_wind_clock():
    for v in AWKWARD:
        assert bits(c.value_from_float64(roundtrip(c.float64_msg(v)))) == bits(v)
    g = np.array([0.8, -0.1, 0.5]) / np.linalg.norm([0.8, -0.1, 0.5])
    stamp, back = c.reference_from_msg(roundtrip(c.reference_to_msg(700_000_001, g)))
    assert stamp == 700_000_001 and bits(back) == bits(g)
    stamp, w = c.wind_from_msg(roundtrip(c.wind_to_msg(5, AWKWARD[:3])))
    assert stamp == 5 and bits(w) == bits(AWKWARD[:3])
    assert c.ns_from_clock(c.clock_msg(42)) == 42


def test_tracking_and_weights():
    values = {name: float(i) / 7 for i, name in enumerate(reversed(topics.TRACKING_NAMES))}
    values["extra"] = -0.0
    msg = roundtrip(c.tracking_to_msg(3, values))
    assert list(msg.name) == [*topics.TRACKING_NAMES, "extra"]
    stamp, back = c.scalars_from_msg(msg)
    assert stamp == 3 and back == values and bits(back["extra"]) == bits(-0.0)

    rng = np.random.default_rng(1)
    cx, cy, cz = rng.normal(size=(3, topics.WEIGHT_COUNT))
    msg = roundtrip(c.weights_to_msg(9, cx, cy, cz))
    assert list(msg.name) == list(topics.weight_names())
    stamp, bx, by, bz = c.weights_from_msg(msg)
    assert stamp == 9 and bits(bx) == bits(cx) and bits(by) == bits(cy) and bits(bz) == bits(cz)
    with pytest.raises(ValueError):
        c.weights_to_msg(0, cx, cy, cz[:-1])


def test_msg_to_dict():
    d = c.msg_to_dict(c.scalars_to_msg(1_000_000_005, ["a"], [2.5]))
    assert d == {"header": {"stamp": 1_000_000_005, "frame_id": "ground"}, "name": ["a"],
                 "position": [2.5], "velocity": [], "effort": []}


def test_diagnostics():
    s = diagnostics.status("controller", "ERROR", "stale input", {"rejected_sets": 3, "age_s": 0.62})
    a = roundtrip(diagnostics.array(1_500_000_000, [s, diagnostics.status("plant", diagnostics.OK, "")]))
    assert diagnostics.array_stamp_ns(a) == 1_500_000_000
    d = diagnostics.status_to_dict(a.status[0])
    assert d == {"level": "ERROR", "name": "kitetrack/controller", "message": "stale input", "hardware_id": "",
                 "values": {"rejected_sets": "3", "age_s": "0.62"}}
    assert diagnostics.status_to_dict(a.status[1])["level"] == "OK"
    assert diagnostics.status("x", 3, "").level == diagnostics.STALE
    with pytest.raises(ValueError):
        diagnostics.status("x", "BAD", "")


def test_direct_cdr_encoders_match_the_message_path():
    """cdr_* give the canonical bytes (zero padding, exact length) of the same message:
    rclpy decodes them to an equal message, rosbags re-encodes them unchanged."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    rng = np.random.default_rng(5)
    m = make_set(rng, 1_234_567_891)
    w = rng.normal(size=(3, topics.WEIGHT_COUNT))
    values = {n: float(i) for i, n in enumerate(topics.TRACKING_NAMES)}
    cases = [
        *zip(c.cdr_measurement(m).values(), c.measurement_to_msgs(m).values()),
        (c.cdr_float64(AWKWARD[1]), c.float64_msg(AWKWARD[1])),
        (c.cdr_clock(-3), c.clock_msg(-3)),
        (c.cdr_point_stamped(7, AWKWARD[:3], "ab"), c.point_stamped(7, AWKWARD[:3], "ab")),
        (c.cdr_vector3_stamped(7, AWKWARD[3:], ""), c.vector3_stamped(7, AWKWARD[3:], "")),
        (c.cdr_tracking(8, values), c.tracking_to_msg(8, values)),
        (c.cdr_weights(9, *w), c.weights_to_msg(9, *w)),
        (c.cdr_scalars(10, [], []), c.scalars_to_msg(10, [], [])),
        (c.cdr_scalars(11, ["abc"], [1.0], "xyz12"), c.scalars_to_msg(11, ["abc"], [1.0], "xyz12")),
    ]
    for data, msg in cases:
        cls = type(msg)
        msgtype = f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"
        back = deserialize_message(data, cls)
        # repr: exact floats, and NaN (the test set's attitude) compares equal to itself
        assert repr(c.msg_to_dict(back)) == repr(c.msg_to_dict(msg)), msgtype
        assert store.serialize_cdr(store.deserialize_cdr(data, msgtype), msgtype) == data, msgtype


def test_an_imu_field_flagged_no_estimate_reads_as_nan_not_as_zeros():
    """sensor_msgs/Imu: covariance[0] = −1 means the field has no estimate (a driver without an
    accelerometer leaves it 0); read as data, the zeros made the kite fall freely (a review).
    The orientation's flag, which kitetrack's own INS sets, changes nothing: it is not read."""
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.header.stamp = c.time_from_ns(5)
    msg.angular_velocity.x, msg.linear_acceleration.z = 0.25, 9.5
    msg.orientation_covariance[0] = -1.0
    sample = c.imu_from_msg(roundtrip(msg))
    assert sample.stamp_ns == 5 and sample.angular_velocity.tolist() == [0.25, 0.0, 0.0]
    assert sample.specific_force.tolist() == [0.0, 0.0, 9.5]
    msg.linear_acceleration_covariance[0] = -1.0
    flagged = c.imu_from_msg(roundtrip(msg))
    assert np.isnan(flagged.specific_force).all() and flagged.angular_velocity.tolist() == [0.25, 0.0, 0.0]
    msg.angular_velocity_covariance[0] = -1.0
    assert np.isnan(c.imu_from_msg(roundtrip(msg)).angular_velocity).all()
