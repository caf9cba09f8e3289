"""kite_msgs_py.navigation: an INS/GNSS solution → the contract's measurement set (no ROS).

The round trip is the main check: a contract set (the scripted kite of the controller
tests) is turned into what an INS in the pod would report (ENU frame, sensor body frame
mounted at some rotation, lever arm, specific force, body-frame twist), and the adapter
must give the set back. The hand-computed cases pin the conventions that a round trip alone
would not (which way the ground frame points, the sign of gravity, the lever-arm terms).
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from kite_msgs_py.config import ConfigError
from kite_msgs_py.frames import matrix_from_quaternion, quaternion_from_matrix
from kite_msgs_py.measurement import MeasurementSet
from kite_msgs_py.navigation import (DROP_REASONS, ImuSample, NavAdapterConfig, NavigationAdapter, Odometry,
                                     ground_rotation, measurement_from_navigation, navigation_from_measurement,
                                     rotation_from_quaternion)
from scripted_kite import T0_NS, circle_set

MS = 1_000_000  # ns


def _rot(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def ins_view(m: MeasurementSet, cfg: NavAdapterConfig, mounting: np.ndarray, omega=(0.0, 0.0, 0.0)):
    """What an INS (body frame = the contract's body frame turned by ``mounting``) reports for
    the kite state ``m``: the library's inverse, checked here against one written out anew."""
    odometry, imu, wind = navigation_from_measurement(m, cfg, mounting, omega, child_frame_id="")
    r_ng = ground_rotation(cfg.wind_from).T
    r_nb = r_ng @ matrix_from_quaternion(m.attitude) @ mounting  # sensor body -> ENU
    offset, omega = np.asarray(cfg.sensor_offset), np.asarray(omega, dtype=float)
    lever = np.cross(omega, offset)
    np.testing.assert_allclose(odometry.position, r_ng @ m.position + np.asarray(cfg.station_position) - r_nb @ offset,
                               atol=1e-9)
    velocity = r_ng @ m.velocity - r_nb @ lever
    np.testing.assert_allclose(odometry.linear_velocity, r_nb.T @ velocity if cfg.twist_frame == "body" else velocity,
                               atol=1e-12)
    acceleration = r_ng @ m.acceleration - r_nb @ np.cross(omega, lever)
    np.testing.assert_allclose(imu.specific_force, r_nb.T @ (acceleration + np.array([0.0, 0.0, cfg.gravity])),
                               atol=1e-12)
    np.testing.assert_allclose(rotation_from_quaternion(odometry.orientation), r_nb, atol=1e-12)
    np.testing.assert_allclose(wind, r_ng @ (m.apparent_wind + m.velocity), atol=1e-12)
    return odometry, imu, wind


def assert_same_set(got: MeasurementSet, want: MeasurementSet, tol: float = 1e-9) -> None:
    assert got.stamp_ns == want.stamp_ns
    for name in ("position", "velocity", "acceleration", "apparent_wind"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=0, atol=tol, err_msg=name)
    # q and −q are one rotation; quaternion_from_matrix picks w >= 0 for both
    np.testing.assert_allclose(matrix_from_quaternion(got.attitude), matrix_from_quaternion(want.attitude),
                               rtol=0, atol=tol)


# ----------------------------------------------------------------------------- the map
@pytest.mark.parametrize("wind_from, mounting, offset, twist_frame, omega", [
    (270.0, np.eye(3), (0.0, 0.0, 0.0), "body", (0.0, 0.0, 0.0)),
    (0.0, _rot((1, 0, 0), math.pi), (0.0, 0.0, 0.0), "body", (0.0, 0.0, 0.0)),  # mounted upside down
    (123.4, _rot((1, 2, 3), 0.7), (0.3, -0.2, 4.0), "body", (0.2, -0.5, 0.9)),  # tilted, 4 m lever, turning
    (359.9, _rot((0, 1, 1), -2.0), (1.0, 1.0, -1.0), "world", (-0.4, 0.1, 0.3)),
])
def test_an_ins_view_of_a_contract_set_maps_back_to_it(wind_from, mounting, offset, twist_frame, omega):
    pod_axis = tuple(mounting.T @ np.array([0.0, 0.0, -1.0]))  # the contract body's −z in the sensor frame
    cfg = NavAdapterConfig(wind_from=wind_from, station_position=(12.0, -7.5, 1.25), pod_axis=pod_axis,
                           sensor_offset=offset, twist_frame=twist_frame)
    for k in (0, 7, 31):
        want = circle_set(k, wind=(6.0, 0.5, -0.2))
        odometry, imu, wind = ins_view(want, cfg, mounting, omega)
        assert_same_set(measurement_from_navigation(odometry, imu, wind, cfg), want)


def test_the_angular_acceleration_term_of_the_lever_arm_round_trips_and_is_what_leaving_it_out_costs():
    """A tilted sensor 4 m from the kite's point, turning and speeding its turn up: the map with
    ω̇ inverts the INS's view; without it the acceleration is off by exactly R(ω̇ × o) (4.0 m/s²
    here), position and velocity not at all."""
    mounting = _rot((1, 2, 3), 0.7)
    offset, omega, omega_dot = (0.3, -0.2, 4.0), (0.2, -0.5, 0.9), (0.3, -1.0, 0.7)
    cfg = NavAdapterConfig(wind_from=123.4, pod_axis=tuple(mounting.T @ np.array([0.0, 0.0, -1.0])),
                           sensor_offset=offset)
    want = circle_set(7, wind=(6.0, 0.5, -0.2))
    odometry, imu, wind = navigation_from_measurement(want, cfg, mounting, omega, angular_acceleration=omega_dot)
    assert_same_set(measurement_from_navigation(odometry, imu, wind, cfg, angular_acceleration=omega_dot), want)
    without = measurement_from_navigation(odometry, imu, wind, cfg)
    r_gb = ground_rotation(cfg.wind_from) @ rotation_from_quaternion(odometry.orientation)
    np.testing.assert_allclose(want.acceleration - without.acceleration, r_gb @ np.cross(omega_dot, offset),
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.cross(omega_dot, offset), (-3.86, -0.99, 0.24), atol=1e-12)  # 3.99 m/s²
    np.testing.assert_array_equal(without.position, measurement_from_navigation(odometry, imu, wind, cfg,
                                                                                angular_acceleration=omega_dot).position)


def test_a_sensor_speeding_its_turn_up_by_hand():
    """Level sensor at rest, its turn rate about the vertical growing at 1 rad/s²; the kite's
    point 2 m ahead along body x accelerates sideways at ω̇ × o = (0, 2, 0) m/s²."""
    cfg = NavAdapterConfig(wind_from=270.0, sensor_offset=(2.0, 0.0, 0.0), wind_source="parameter", wind_speed=6.0)
    m = measurement_from_navigation(Odometry(0, "map", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0)),
                                    ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)), np.array([6.0, 0.0, 0.0]),
                                    cfg, wind_in_ground=True, angular_acceleration=(0.0, 0.0, 1.0))
    np.testing.assert_allclose(m.acceleration, (0.0, 2.0, 0.0), atol=1e-15)


def test_the_ground_frame_points_downwind_with_the_origin_at_the_station():
    el = math.radians(30.0)
    up = 300.0 * math.sin(el)
    across = 300.0 * math.cos(el)
    kite_downwind = (across, 0.0, up)
    cases = {  # wind from → where "downwind" lies in ENU
        270.0: (across, 0.0, up),  # a westerly blows east
        0.0: (0.0, -across, up),  # a northerly blows south
        90.0: (-across, 0.0, up),
        225.0: (across / math.sqrt(2), across / math.sqrt(2), up),  # from the south-west: north-east
    }
    station = np.array([100.0, 200.0, 3.0])
    for wind_from, enu in cases.items():
        cfg = NavAdapterConfig(wind_from=wind_from, station_position=tuple(station), wind_source="parameter",
                               wind_speed=1.0)
        odometry = Odometry(0, "map", station + np.array(enu), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
        imu = ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, cfg.gravity))
        m = measurement_from_navigation(odometry, imu, np.array([1.0, 0.0, 0.0]), cfg, wind_in_ground=True)
        np.testing.assert_allclose(m.position, kite_downwind, rtol=0, atol=1e-12)
        # y = z × x: the left of a kite facing downwind
        np.testing.assert_allclose(ground_rotation(wind_from) @ (np.cross((0, 0, 1), ground_rotation(wind_from).T
                                                                          @ np.array([1.0, 0.0, 0.0]))),
                                   (0.0, 1.0, 0.0), atol=1e-15)


def test_a_sensor_at_rest_has_no_kinematic_acceleration_whatever_its_tilt():
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0)
    for rot in (np.eye(3), _rot((1, 1, 0), 0.9), _rot((0, 0, 1), 2.5) @ _rot((1, 0, 0), 0.4)):
        q = quaternion_from_matrix(rot)
        reading = rotation_from_quaternion(q).T @ np.array([0.0, 0.0, 9.81])  # an accelerometer reads +g up
        m = measurement_from_navigation(Odometry(0, "map", (0.0, 0.0, 10.0), q, (0.0, 0.0, 0.0)),
                                        ImuSample(0, (0.0, 0.0, 0.0), reading), np.array([6.0, 0.0, 0.0]), cfg,
                                        wind_in_ground=True)
        np.testing.assert_allclose(m.acceleration, 0.0, atol=1e-14)
        np.testing.assert_allclose(m.apparent_wind, (6.0, 0.0, 0.0), atol=0)  # v_w − ṙ, at rest


def test_the_lever_arm_of_a_turning_sensor_by_hand():
    """Level sensor at the ENU origin, turning about the vertical at 0.5 rad/s; the kite's point
    2 m ahead along body x: it moves at ω × o = (0, 1, 0) m/s and accelerates towards the axis at
    ω²|o| = 0.5 m/s² (frame: wind from the west, so ground = ENU)."""
    cfg = NavAdapterConfig(wind_from=270.0, sensor_offset=(2.0, 0.0, 0.0), wind_source="parameter", wind_speed=6.0)
    m = measurement_from_navigation(Odometry(0, "map", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0)),
                                    ImuSample(0, (0.0, 0.0, 0.5), (0.0, 0.0, 9.81)), np.array([6.0, 0.0, 0.0]),
                                    cfg, wind_in_ground=True)
    np.testing.assert_allclose(m.position, (2.0, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(m.velocity, (0.0, 1.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(m.acceleration, (-0.5, 0.0, 0.0), atol=1e-15)


def test_unusable_navigation_data_is_refused_with_its_reason():
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0)
    good = Odometry(0, "map", (100.0, 0.0, 100.0), (0.0, 0.0, 0.0, 1.0), (0.0, 20.0, 0.0))
    imu = ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81))
    wind = np.array([6.0, 0.0, 0.0])
    cases = {
        "position is not finite": Odometry(0, "map", (math.nan, 0.0, 100.0), good.orientation, good.linear_velocity),
        "orientation is not a unit quaternion (length 1.1)": Odometry(0, "map", good.position, (0.0, 0.0, 0.0, 1.1),
                                                                      good.linear_velocity),
        "attitude undefined: airspeed 1.1e-15 m/s is below 1 m/s": Odometry(0, "map", good.position, good.orientation,
                                                             (6.0, 0.0, 0.0)),  # moving with the air
    }
    for reason, odometry in cases.items():
        with pytest.raises(ValueError, match=f"^{re.escape(reason)}$"):
            measurement_from_navigation(odometry, imu, wind, cfg, wind_in_ground=True)
    with pytest.raises(ValueError, match="^specific force is not finite$"):
        measurement_from_navigation(good, ImuSample(0, (0.0, 0.0, 0.0), (0.0, math.inf, 9.81)), wind, cfg)


@pytest.mark.parametrize("changes, message", [
    ({"pod_axis": (0.0, 0.0, 0.0)}, "adapter.pod_axis = [0.0, 0.0, 0.0] is out of range: must be a unit vector "
                                    "(its length is 0)"),
    ({"pod_axis": (0.0, -1.0)}, "adapter.pod_axis = (0.0, -1.0) is not allowed: must be a list of 3 numbers"),
    ({"wind_from": 360.0}, "adapter.wind_from = 360.0 is out of range: must be >= 0.0 and < 360.0 [deg]"),
    ({"twist_frame": "child"}, "adapter.twist_frame = 'child' is not allowed: must be one of 'body', 'world'"),
    ({"rate": -1.0}, "adapter.rate = -1.0 is out of range: must be >= 0.0 and <= 1000.0 [Hz]"),
    ({"nav_frame": 5}, "adapter.nav_frame = 5 has the wrong type: expected a string"),
    ({"angular_acceleration_window": 1.5}, "adapter.angular_acceleration_window = 1.5 is out of range: must be "
                                           ">= 0.0 and <= 1.0 [s]"),
    ({"wind_source": "parameter"}, "adapter.wind_speed = 0.0 is out of range: must be > 0 [m/s] with "
                                   "adapter.wind_source = 'parameter' (the attitude follows the airflow)"),
])
def test_a_bad_setting_is_refused_in_one_line(changes, message):
    with pytest.raises(ConfigError) as info:
        NavAdapterConfig.from_dict(changes)
    assert str(info.value) == message


# ----------------------------------------------------------------------------- pairing, decimation
def _stream(adapter: NavigationAdapter, t_end_ms: int, imu_gap=(None, None), odometry_first: bool = False,
            cfg: NavAdapterConfig | None = None):
    """Odometry at 50 Hz from T0, IMU at 100 Hz 3 ms after each 10-ms tick, merged in stamp
    order (the odometry first within a tick if ``odometry_first``); each IMU sample's
    specific force carries its stamp in x, so a test can see which one was paired."""
    cfg = cfg or adapter.config
    events = []
    for t in range(0, t_end_ms, 20):
        m = circle_set(t // 100, stamp=T0_NS + t * MS) if t % 100 == 0 else circle_set(0, stamp=T0_NS + t * MS)
        odometry, _, _ = ins_view(m, cfg, np.eye(3))
        events.append((t - (5 if odometry_first else 0), 0, odometry))
    for t in range(3, t_end_ms + 30, 10):
        if imu_gap[0] is not None and imu_gap[0] < t < imu_gap[1]:
            continue
        events.append((t, 1, ImuSample(T0_NS + t * MS, (0.0, 0.0, 0.0), (float(t), 0.0, cfg.gravity))))
    sets = []
    for _, kind, item in sorted(events, key=lambda e: (e[0], e[1])):
        sets += adapter.add_odometry(item) if kind == 0 else adapter.add_imu(item)
    return sets


def _stamps_ms(sets) -> list[int]:
    return [(m.stamp_ns - T0_NS) // MS for m in sets]


def test_one_set_per_tenth_of_a_second_paired_with_the_nearest_imu_sample():
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0)
    adapter = NavigationAdapter(cfg)
    sets = _stream(adapter, 2000)
    assert _stamps_ms(sets) == list(range(0, 2000, 100))
    # the 3-ms-late sample is nearer than the 7-ms-early one (f carries its stamp)
    for m, t in zip(sets, range(0, 2000, 100)):
        odometry, _, _ = ins_view(circle_set(t // 100, stamp=m.stamp_ns), cfg, np.eye(3))
        for imu_ms, same in ((t + 3, True), (t - 7, False)):
            other = measurement_from_navigation(odometry, ImuSample(0, (0.0, 0.0, 0.0), (imu_ms, 0.0, cfg.gravity)),
                                                np.array([6.0, 0.0, 0.0]), cfg, wind_in_ground=True)
            assert np.array_equal(other.acceleration, m.acceleration) == same
    assert adapter.counters == {"sets": 20, "odometry": 100, "imu": 203, "wind": 0, "decimated": 80,
                                "no_imu": 0, "no_wind": 0, "invalid": 0, "out_of_order": 0, "glitch": 0, "overflow": 0,
                                "imu_out_of_order": 0,
                                "imu_glitches": 0, "wind_invalid": 0, "wind_upwind": 0, "restarts": 0, "restarted": 0}
    # an odometry message that comes before the IMU samples around it pairs the same
    early = NavigationAdapter(cfg)
    assert [m.stamp_ns for m in _stream(early, 2000, odometry_first=True)] == [m.stamp_ns for m in sets]


def test_every_odometry_message_without_decimation():
    adapter = NavigationAdapter(NavAdapterConfig(wind_source="parameter", wind_speed=6.0, rate=0.0))
    assert _stamps_ms(_stream(adapter, 1000)) == list(range(0, 1000, 20))


def test_an_imu_gap_drops_the_sets_it_covers_and_no_other():
    """No IMU sample between 450 and 1050 ms: the odometry taken at 500, 600 … 1000 ms waits
    for the IMU to resume, finds nothing within 20 ms and is dropped (6); the odometry between
    them, which came while they waited, was decimated; from 1060 ms, 0.1 s after 400 ms's set,
    one set per 0.1 s again."""
    adapter = NavigationAdapter(NavAdapterConfig(wind_source="parameter", wind_speed=6.0))
    sets = _stream(adapter, 2000, imu_gap=(450, 1050))
    assert _stamps_ms(sets) == [0, 100, 200, 300, 400, *range(1060, 2000, 100)]
    assert adapter.counters["no_imu"] == 6
    assert adapter.counters["sets"] + adapter.counters["no_imu"] + adapter.counters["decimated"] == 100


def test_the_wind_topic_and_its_timeout():
    cfg = NavAdapterConfig(wind_from=270.0, wind_timeout=5.0)
    adapter = NavigationAdapter(cfg)
    m = circle_set(0)
    odometry, imu, wind = ins_view(m, cfg, np.eye(3))
    adapter.add_imu(imu)
    assert adapter.add_odometry(odometry) == [] and adapter.counters["no_wind"] == 1  # none yet
    adapter.add_wind(m.stamp_ns - 6_000_000_000, wind, "map")  # 6 s before: too old
    later = [ins_view(circle_set(k), cfg, np.eye(3)) for k in (1, 2, 3)]
    adapter.add_imu(later[0][1])
    assert adapter.add_odometry(later[0][0]) == [] and adapter.counters["no_wind"] == 2
    adapter.add_wind(m.stamp_ns, later[1][2], "map")  # ENU, the odometry's frame
    adapter.add_imu(later[1][1])
    (got,) = adapter.add_odometry(later[1][0])
    assert_same_set(got, circle_set(2))
    adapter.add_wind(m.stamp_ns, circle_set(3).apparent_wind + circle_set(3).velocity, "ground")
    adapter.add_imu(later[2][1])
    (got,) = adapter.add_odometry(later[2][0])
    assert_same_set(got, circle_set(3))
    # a wind in some other frame is not taken for ENU
    adapter.add_wind(m.stamp_ns, later[1][2], "odom")
    nxt = ins_view(circle_set(4), cfg, np.eye(3))
    adapter.add_imu(nxt[1])
    assert adapter.add_odometry(nxt[0]) == [] and adapter.counters["no_wind"] == 3
    assert adapter.last_invalid == "wind frame 'odom' is neither 'ground' nor the odometry's 'map'"
    assert adapter.counters["wind_upwind"] == 0


def test_bad_odometry_is_counted_and_the_stream_goes_on():
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=10.0, rate=0.0, nav_frame="map")
    adapter = NavigationAdapter(cfg)
    views = [ins_view(circle_set(k), cfg, np.eye(3)) for k in range(5)]
    for odometry, imu, _ in views:
        adapter.add_imu(imu)
    made = []
    o = views[0][0]
    made += adapter.add_odometry(o)
    made += adapter.add_odometry(Odometry(views[1][0].stamp_ns, "map", (math.nan, 0, 0), o.orientation,
                                          o.linear_velocity))
    made += adapter.add_odometry(Odometry(views[2][0].stamp_ns, "odom", o.position, o.orientation,
                                          o.linear_velocity))
    made += adapter.add_odometry(views[0][0])  # a repeat
    made += adapter.add_odometry(views[3][0])
    assert [m.stamp_ns for m in made] == [views[0][0].stamp_ns, views[3][0].stamp_ns]
    assert adapter.counters["invalid"] == 2 and adapter.counters["out_of_order"] == 1
    assert adapter.last_invalid == "odometry frame 'odom' is not adapter.nav_frame 'map'"
    assert all(m.is_finite() for m in made)
    assert set(DROP_REASONS) <= set(adapter.counters)


def test_the_orientation_turns_body_velocity_as_rep_103_says():
    """A sensor yawed +90° (counter-clockwise seen from above: body x points north in ENU) moving
    along its body x moves north; with the wind from the north (ground x = south) that is
    −x in the ground frame, and ground y (= z × x) points east."""
    yaw90 = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    cfg = NavAdapterConfig(wind_from=0.0, wind_source="parameter", wind_speed=6.0)
    m = measurement_from_navigation(Odometry(0, "map", (0.0, 0.0, 0.0), yaw90, (20.0, 0.0, 0.0)),
                                    ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)), np.array([6.0, 0.0, 0.0]),
                                    cfg, wind_in_ground=True)
    np.testing.assert_allclose(m.velocity, (-20.0, 0.0, 0.0), atol=1e-12)
    east = measurement_from_navigation(Odometry(0, "map", (5.0, 0.0, 0.0), yaw90, (0.0, 0.0, 0.0)),
                                       ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)), np.array([6.0, 0.0, 0.0]),
                                       cfg, wind_in_ground=True)
    np.testing.assert_allclose(east.position, (0.0, 5.0, 0.0), atol=1e-12)


def test_jittered_stamps_of_a_10_hz_ins_all_make_sets():
    """A 10-Hz INS whose stamps jitter by ±1 ms around the 0.1-s marks: every solution is taken
    (a fixed grid of 0.1-s slots had dropped those on either side of a slot edge)."""
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0)
    adapter = NavigationAdapter(cfg)
    sets = []
    for k in range(100):
        stamp = T0_NS + k * 100 * MS + (MS if k % 2 else -MS)
        odometry, imu, _ = ins_view(circle_set(k, stamp=stamp), cfg, np.eye(3))
        sets += adapter.add_imu(imu) + adapter.add_odometry(odometry)
    assert len(sets) == 100 and adapter.counters["decimated"] == 0


def test_odometry_lagging_a_1_khz_imu_by_a_quarter_second_still_pairs():
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0)
    adapter = NavigationAdapter(cfg)
    sets = []
    for t in range(0, 3000):  # ms: the IMU sample of t, and the odometry of t − 250 ms every 100 ms
        sets += adapter.add_imu(ImuSample(T0_NS + t * MS, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)))
        if t >= 250 and (t - 250) % 100 == 0:
            sets += adapter.add_odometry(ins_view(circle_set(0, stamp=T0_NS + (t - 250) * MS), cfg, np.eye(3))[0])
    assert _stamps_ms(sets) == list(range(0, 2750, 100)) and adapter.counters["no_imu"] == 0


@pytest.mark.parametrize("glitch", ["odometry far ahead", "imu far ahead", "clock stepped back"])
def test_a_stamp_glitch_or_a_clock_step_does_not_stop_the_stream(glitch):
    """One odometry or IMU stamp an hour ahead, or both clocks stepped back 100 s (a driver
    restarted, GPS time taken up): the adapter forgets its history once and makes sets again."""
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0)
    adapter = NavigationAdapter(cfg)
    hour = 3_600_000  # ms

    def solution(t_ms: int):
        odometry, imu, _ = ins_view(circle_set(0, stamp=T0_NS + t_ms * MS), cfg, np.eye(3))
        return odometry, imu

    made = []
    for k in range(30):
        t = k * 100 if glitch != "clock stepped back" or k < 10 else (k * 100 - 100_000)
        odometry, imu = solution(t)
        if k == 10 and glitch == "odometry far ahead":
            adapter.add_odometry(solution(t + hour)[0])
        if k == 10 and glitch == "imu far ahead":
            adapter.add_imu(solution(t + hour)[1])
        made += adapter.add_imu(imu) + adapter.add_odometry(odometry)
    assert len(made) >= 28 and adapter.counters["restarts"] == 1
    # the IMU sample of the step comes first (3 ms after the last odometry's 0.9 s: 99.9 s back)
    assert adapter.last_restart == {"odometry far ahead": "odometry stamps went back 3.6e+03 s",
                                    "imu far ahead": "IMU stamps went back 3.6e+03 s",
                                    "clock stepped back": "IMU stamps went back 99.9 s"}[glitch]
    stamps = [m.stamp_ns for m in made]
    assert stamps[-19:] == sorted(stamps[-19:])
    # every odometry message is a set, a drop by reason or waiting: also those a restart forgot
    # (they went uncounted; a review)
    c = adapter.counters
    assert c["odometry"] == c["sets"] + sum(c[r] for r in DROP_REASONS) + adapter.pending


def test_an_imu_in_another_frame_than_the_odometry_s_body_is_refused():
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0)
    odometry, imu, _ = ins_view(circle_set(0), cfg, np.eye(3))
    odometry = Odometry(odometry.stamp_ns, "map", odometry.position, odometry.orientation, odometry.linear_velocity,
                        "base_link")
    imu = ImuSample(imu.stamp_ns, imu.angular_velocity, imu.specific_force, "imu_link")
    adapter = NavigationAdapter(cfg)
    adapter.add_imu(imu)
    assert adapter.add_odometry(odometry) == []
    assert adapter.last_invalid == ("IMU frame 'imu_link' is not the odometry's child frame 'base_link' "
                                    "(adapter.check_frames)")
    trusting = NavigationAdapter(cfg.replace(check_frames=False))
    trusting.add_imu(imu)
    assert len(trusting.add_odometry(odometry)) == 1


def test_wind_wait_pairs_each_odometry_with_the_wind_of_its_own_stamp():
    """A wind estimated per sample (kite-fly --ins): an odometry message that arrives before its
    wind waits for it, instead of flying the previous sample's gust; with the wind stream
    stopped it is dropped as no_wind once the odometry is wind_timeout past it."""
    cfg = NavAdapterConfig(wind_wait=True, rate=0.0, wind_timeout=1.0)
    adapter = NavigationAdapter(cfg)
    made = []
    for k in range(5):
        m = circle_set(k, wind=(6.0 + k, 0.0, 0.0))  # a gust that changes every sample
        odometry, imu, wind = ins_view(m, cfg, np.eye(3))
        made += adapter.add_imu(imu) + adapter.add_odometry(odometry)  # before its wind
        assert len(made) == k
        made += adapter.add_wind(m.stamp_ns, wind, "map")
        assert_same_set(made[-1], m)
    for k in range(5, 20):  # no more wind
        made += adapter.add_imu(ins_view(circle_set(k), cfg, np.eye(3))[1])
        made += adapter.add_odometry(ins_view(circle_set(k), cfg, np.eye(3))[0])
    assert len(made) == 5 and adapter.counters["no_wind"] == 4  # 0.5 … 0.8 s: more than 1 s before 1.9 s


# ----------------------------------------------------------------------------- ω̇ from the body rates
_W0, _ALPHA, _BETA = np.array([0.2, -0.5, 0.9]), np.array([0.3, -1.0, 0.7]), np.array([-0.4, 0.6, 0.2])


def rate(t: float) -> np.ndarray:
    return _W0 + _ALPHA * t + _BETA * t * t


def rate_dot(t: float) -> np.ndarray:
    return _ALPHA + 2.0 * _BETA * t


def _turning_sensor_stream(cfg: NavAdapterConfig, imu_times_ms, odometry_ms=range(0, 1000, 20)):
    """A tilted INS 4 m from the kite's point whose body rate follows
    ω(t) = ω0 + α t + β t² (t [s] from T0): each odometry message is what it reports for the
    circling kite, and the IMU samples at the odometry stamps carry the specific force of that
    turn; the others carry the body rate only (the adapter pairs the nearest one)."""
    mounting = _rot((1, 2, 3), 0.7)
    truth, events = {}, []
    for t in odometry_ms:
        m = circle_set(0, stamp=T0_NS + t * MS, wind=(6.0, 0.5, -0.2))
        odometry, imu, _ = navigation_from_measurement(m, cfg, mounting, rate(t * 1e-3), child_frame_id="",
                                                       angular_acceleration=rate_dot(t * 1e-3))
        truth[m.stamp_ns] = (m, odometry, imu)
        events.append((t, 0, odometry))
    for t in imu_times_ms:
        stamp = T0_NS + round(t * MS)
        sample = truth[stamp][2] if stamp in truth else ImuSample(stamp, rate(t * 1e-3), (0.0, 0.0, cfg.gravity))
        events.append((t, 1, sample))
    return truth, sorted(events, key=lambda e: (e[0], e[1]))


#: the turning sensor's mounting (its pod axis) and lever arm, every set made
_TURNING = dict(wind_from=123.4, pod_axis=tuple(_rot((1, 2, 3), 0.7).T @ np.array([0.0, 0.0, -1.0])),
                sensor_offset=(0.3, -0.2, 4.0), rate=0.0, wind_timeout=10.0)


def _feed(adapter: NavigationAdapter, events, wind=(6.0, 0.5, -0.2)):
    adapter.add_wind(T0_NS, wind, "ground")
    sets = []
    for _, kind, item in events:
        sets += adapter.add_odometry(item) if kind == 0 else adapter.add_imu(item)
    return sets


def test_the_window_s_fit_of_the_body_rates_gives_the_turning_sensor_s_kite_point_exactly():
    """200-Hz body rates with a quadratic in time: a window centred on the stamp fits its slope
    exactly (the t² term has no slope over symmetric samples), so every set is the kite's own
    state to 1e-9; without the window every acceleration is off by R(ω̇(t) × o), 1.4–4.0 m/s²."""
    imu_ms = [t * 5 for t in range(-20, 230)]
    for window, exact in ((0.05, True), (0.1, True), (0.0, False)):
        cfg = NavAdapterConfig(angular_acceleration_window=window, **_TURNING)
        truth, events = _turning_sensor_stream(cfg, imu_ms)
        adapter = NavigationAdapter(cfg)
        sets = _feed(adapter, events)
        assert [m.stamp_ns for m in sets] == sorted(truth), window
        for m in sets:
            want, odometry, _ = truth[m.stamp_ns]
            if exact:
                assert_same_set(m, want)
            else:
                r_gb = ground_rotation(cfg.wind_from) @ rotation_from_quaternion(odometry.orientation)
                omega_dot = rate_dot((m.stamp_ns - T0_NS) * 1e-9)
                np.testing.assert_allclose(want.acceleration - m.acceleration,
                                           r_gb @ np.cross(omega_dot, cfg.sensor_offset), rtol=0, atol=1e-9)
        assert adapter.counters["no_imu"] == 0


def test_with_the_window_a_set_waits_for_the_body_rates_after_its_stamp():
    """Half a 0.1-s window: the odometry at 100 ms becomes a set with the IMU sample at 150 ms,
    not before; 5-ms samples up to 145 ms give none."""
    cfg = NavAdapterConfig(angular_acceleration_window=0.1, **_TURNING)
    truth, events = _turning_sensor_stream(cfg, [t * 5 for t in range(0, 31)], odometry_ms=[100])
    adapter = NavigationAdapter(cfg)
    assert _feed(adapter, [e for e in events if e[0] < 150]) == []
    assert adapter.pending == 1
    (m,) = _feed(adapter, [e for e in events if e[0] == 150])
    assert m.stamp_ns == T0_NS + 100 * MS


def test_a_window_without_body_rates_on_both_sides_of_the_stamp_drops_the_odometry():
    """IMU samples every 5 ms but none in (100, 160) ms: within ±25 ms of the odometry at 100
    and 120 ms there are samples only up to its stamp, at 140 and 160 ms only from it, so those
    four are dropped as no_imu rather than flown with a one-sided (lagged or leading) ω̇; the
    others make sets, exact where the window's samples lie symmetric about the stamp (40, 60,
    200–240 ms). Where the gap makes them lopsided (80 ms: 55–100 ms, their mean 2.5 ms before
    the stamp; 180 ms: 160–205 ms, 2.5 ms after) the fitted slope of the t² term is 2β·τ̄, which
    is 0.015 m/s² at the kite's point. A non-finite body rate in a window (62 ms, in the windows
    of 40, 60 and 80 ms) is left out of the fit, and so is a malformed one (63 ms)."""
    cfg = NavAdapterConfig(angular_acceleration_window=0.05, **_TURNING)
    imu_ms = [t * 5 for t in range(0, 60) if not 100 < t * 5 < 160]
    truth, events = _turning_sensor_stream(cfg, imu_ms, odometry_ms=range(40, 260, 20))
    events.append((62, 1, ImuSample(T0_NS + 62 * MS, (math.nan, 0.0, 0.0), (0.0, 0.0, 9.81))))
    events.append((63, 1, ImuSample(T0_NS + 63 * MS, (0.1, 0.2), (0.0, 0.0, 9.81))))  # malformed: left out too
    events.sort(key=lambda e: (e[0], e[1]))
    adapter = NavigationAdapter(cfg)
    sets = _feed(adapter, events)
    assert [(m.stamp_ns - T0_NS) // MS for m in sets] == [40, 60, 80, 180, 200, 220, 240]
    assert adapter.counters["no_imu"] == 4
    lopsided = {80: -2.5e-3, 180: 2.5e-3}  # the fitted samples' mean time from the stamp [s]
    for m in sets:
        want, odometry, _ = truth[m.stamp_ns]
        mean_offset = lopsided.get((m.stamp_ns - T0_NS) // MS)
        if mean_offset is None:
            assert_same_set(m, want)
            continue
        r_gb = ground_rotation(cfg.wind_from) @ rotation_from_quaternion(odometry.orientation)
        bias = r_gb @ np.cross(2.0 * _BETA * mean_offset, cfg.sensor_offset)
        np.testing.assert_allclose(m.acceleration, want.acceleration + bias, rtol=0, atol=1e-9)
        assert np.linalg.norm(bias) == pytest.approx(0.0148, abs=1e-4)


def _fly_in_wind(adapter: NavigationAdapter, came_from: float, ks, speed: float = 6.0, send_wind: bool = True) -> int:
    """Samples ``ks`` of the circling kite (an ideal INS at its point, mounted level) in a wind
    of ``speed`` [m/s] coming from ``came_from`` [deg clockwise from north], each with its
    nav/wind message (ENU) unless not ``send_wind``; returns the sets made."""
    cfg = adapter.config
    psi = math.radians(came_from)
    enu = speed * np.array([-math.sin(psi), -math.cos(psi), 0.0])  # towards where it blows
    made = 0
    for k in ks:
        odometry, imu, _ = ins_view(circle_set(k, wind=ground_rotation(cfg.wind_from) @ enu), cfg, np.eye(3))
        if send_wind:
            adapter.add_wind(odometry.stamp_ns, enu, odometry.frame_id)
        adapter.add_imu(imu)
        made += len(adapter.add_odometry(odometry))
    return made


@pytest.mark.parametrize("wind_from, veer_deg", [(270.0, 0.0), (270.0, 25.0), (10.0, -40.0), (350.0, 30.0)])
def test_the_measured_wind_s_direction_against_wind_from(wind_from, veer_deg):
    """A wind that comes from ``veer_deg`` clockwise of where wind_from says blows to azimuth
    −veer_deg of the ground frame (the controller's reference_azimuth sense) and is reported
    to come from wind_from + veer_deg; the mean is over the sets of the last 10 s of stamps, so
    after 100 sets at 10 Hz of a wind that turned back the report is the new wind's alone."""
    cfg = NavAdapterConfig(wind_from=wind_from, rate=0.0, wind_timeout=10.0)
    adapter = NavigationAdapter(cfg)
    assert adapter.wind_azimuth_deg is None and adapter.wind_from_measured_deg is None
    assert _fly_in_wind(adapter, wind_from + veer_deg, range(0, 30)) == 30
    assert adapter.wind_azimuth_deg == pytest.approx(-veer_deg, abs=1e-9)
    assert adapter.wind_from_measured_deg == pytest.approx((wind_from + veer_deg) % 360.0, abs=1e-9)
    warning = adapter.wind_misalignment()  # beyond the default 20°
    if abs(veer_deg) > 20.0:
        assert warning == (f"the measured mean wind comes from {(wind_from + veer_deg) % 360.0:.0f} deg, "
                           f"{abs(veer_deg):.0f} deg off adapter.wind_from {wind_from:g} (it blows to azimuth "
                           f"{math.radians(-veer_deg):+.2f} rad: move the figure eight, reference_azimuth)")
    else:
        assert warning == ""
    assert _fly_in_wind(adapter, wind_from, range(30, 130)) == 100
    assert adapter.wind_azimuth_deg == pytest.approx(0.0, abs=1e-9) and adapter.wind_misalignment() == ""


def test_no_wind_direction_in_a_calm_or_from_the_wind_parameter():
    cfg = NavAdapterConfig(rate=0.0, wind_timeout=10.0, min_airspeed=0.0)
    adapter = NavigationAdapter(cfg)
    assert _fly_in_wind(adapter, 211.0, range(5), speed=0.58) == 5  # 0.58 m/s
    assert adapter.wind_azimuth_deg is None
    fixed = NavigationAdapter(NavAdapterConfig(wind_source="parameter", wind_speed=6.0))
    _stream(fixed, 500)
    assert fixed.counters["sets"] == 5 and fixed.wind_azimuth_deg is None


def test_a_window_s_wait_is_no_overflow_and_no_long_wait():
    """A 200-Hz INS with every solution taken (rate 0) and a 0.5-s window: 50 odometry messages
    wait for the body rates 0.25 s after them at any moment, which is the window's need, not a
    lagging IMU: every set is made, none overflows, none counts as waiting long. With the IMU
    stopped at 0.6 s, what waits beyond that need overflows, and the queue stays bounded."""
    cfg = NavAdapterConfig(angular_acceleration_window=0.5, **_TURNING)
    odometry_ms = range(0, 1200, 5)

    def fly(imu_ms, cfg=cfg):
        truth, events = _turning_sensor_stream(cfg, imu_ms, odometry_ms=odometry_ms)
        adapter = NavigationAdapter(cfg)
        adapter.add_wind(T0_NS, (6.0, 0.5, -0.2), "ground")
        longest = 0
        for _, kind, item in events:
            adapter.add_odometry(item) if kind == 0 else adapter.add_imu(item)
            longest = max(longest, adapter.waiting_long)
        return adapter, longest

    adapter, longest = fly([t * 5 for t in range(-60, 300)])  # to 1495 ms: every stamp + 250 ms
    assert adapter.counters["sets"] == 240 and adapter.counters["overflow"] == 0 and longest == 0
    assert adapter.pending == 0
    stopped, longest = fly([t * 5 for t in range(-60, 121)])  # to 600 ms
    c = stopped.counters
    assert c["sets"] == 71  # 0-350 ms: their + 250 ms came
    assert c["overflow"] > 0 and c["sets"] + c["overflow"] + stopped.pending == 240
    # PENDING_MAX waiting long, besides those the 270 ms a set may wait (half the window, the
    # tolerance) keep waiting
    assert stopped.waiting_long <= NavigationAdapter.PENDING_MAX
    assert stopped.pending <= NavigationAdapter.PENDING_MAX + 270 // 5 + 1
    # an IMU whose samples arrive 25-200 ms after their stamps (the odometry's at once) only
    # delays the sets: every one is made, none overflows
    for lag_ms in (25, 100, 200):
        truth, events = _turning_sensor_stream(cfg, [t * 5 for t in range(-60, 300)], odometry_ms=odometry_ms)
        late = sorted((((t + lag_ms if kind == 1 else t), kind, item) for t, kind, item in events),
                      key=lambda e: (e[0], e[1]))
        lagged = NavigationAdapter(cfg)
        lagged.add_wind(T0_NS, (6.0, 0.5, -0.2), "ground")
        for _, kind, item in late:
            lagged.add_odometry(item) if kind == 0 else lagged.add_imu(item)
        assert (lagged.counters["sets"], lagged.counters["overflow"]) == (240, 0), lag_ms
    # at 10 sets/s the stopped IMU's waiting sets stay under PENDING_MAX: they show as waiting long
    decimated, _ = fly([t * 5 for t in range(-60, 121)],
                       NavAdapterConfig(angular_acceleration_window=0.5, **dict(_TURNING, rate=10.0)))
    assert decimated.counters["sets"] == 4 and decimated.pending == 8  # sets 0-300 ms; 400-1100 ms wait
    assert decimated.waiting_long == 6  # 400-900 ms: more than 270 ms behind the newest, 1195 ms


def test_a_window_s_drop_and_a_missing_imu_sample_say_why():
    cfg = NavAdapterConfig(angular_acceleration_window=0.1, **_TURNING)
    truth, events = _turning_sensor_stream(cfg, [100, 150, 160], odometry_ms=[100])
    adapter = NavigationAdapter(cfg)
    assert _feed(adapter, events) == [] and adapter.counters["no_imu"] == 1
    assert adapter.last_invalid == ("0 body rate(s) before and 1 after the stamp within ±50 ms "
                                    "(adapter.angular_acceleration_window): ω̇ needs 3, one on each side")
    plain = NavigationAdapter(NavAdapterConfig(**_TURNING))
    truth, events = _turning_sensor_stream(plain.config, [60, 150], odometry_ms=[100])
    assert _feed(plain, events) == [] and plain.counters["no_imu"] == 1
    assert plain.last_invalid == "no IMU sample within adapter.imu_tolerance (20 ms)"


def test_a_wind_from_the_wrong_way_round_is_told_to_restart():
    cfg = NavAdapterConfig(wind_from=90.0, rate=0.0, wind_timeout=10.0)
    adapter = NavigationAdapter(cfg)
    assert _fly_in_wind(adapter, 270.0, range(3)) == 3  # from the west: 180° off a wind from the east
    assert adapter.counters["wind_upwind"] == 3
    assert adapter.wind_misalignment() == ("the measured mean wind comes from 270 deg, 180 deg off adapter.wind_from "
                                           "90 (it blows against ground x: restart with adapter.wind_from about 270)")


def test_the_restart_advice_is_a_wind_from_the_config_takes_and_a_stopped_wind_says_so():
    """A wind from 359.7° (50 cm/s of it across) against wind_from 180: the advice is 0, which
    adapter.wind_from accepts, not 360, which it refuses. Then the wind stops: the odometry
    after its timeout is no_wind, and last_invalid says why (not an older reason)."""
    cfg = NavAdapterConfig(wind_from=180.0, rate=0.0, wind_timeout=1.0)
    adapter = NavigationAdapter(cfg)
    assert _fly_in_wind(adapter, 359.7, range(3)) == 3
    advice = adapter.wind_misalignment()
    assert advice.endswith("(it blows against ground x: restart with adapter.wind_from about 0)"), advice
    NavAdapterConfig(wind_from=0.0)  # (what it advises is a valid setting)
    _fly_in_wind(adapter, 359.7, range(3, 30), send_wind=False)  # 2.7 s more odometry, no more wind
    assert adapter.counters["no_wind"] == 17  # from 1.3 s on: more than 1 s after the last wind, at 0.2 s
    assert adapter.last_invalid == "no nav/wind within adapter.wind_timeout (1 s) of the stamp"


def _ins_50_hz(cfg: NavAdapterConfig, imu_ahead_ms: int = 0, odometry_ahead_ms: int = 0):
    """4 s of a 50-Hz INS (the IMU sample of each solution, then its odometry), with one IMU
    sample and/or one odometry message stamped ``*_ahead_ms`` ahead of solution 52 (between two
    sets: they are 5 solutions apart) before the real one; (the adapter, the sets made)."""
    adapter = NavigationAdapter(cfg)
    made = []
    for k in range(200):
        odometry, imu, _ = ins_view(circle_set(k % 7, stamp=T0_NS + k * 20 * MS), cfg, np.eye(3))
        if k == 52 and imu_ahead_ms:
            made += adapter.add_imu(dataclasses.replace(imu, stamp_ns=imu.stamp_ns + imu_ahead_ms * MS))
        made += adapter.add_imu(imu)
        if k == 52 and odometry_ahead_ms:
            made += adapter.add_odometry(dataclasses.replace(odometry, stamp_ns=odometry.stamp_ns + odometry_ahead_ms * MS))
        made += adapter.add_odometry(odometry)
    c = adapter.counters
    assert c["odometry"] == c["sets"] + sum(c[r] for r in DROP_REASONS) + adapter.pending
    return adapter, made


def test_one_imu_stamp_far_ahead_restarts_the_imu_history_only():
    """A 50-Hz INS, one IMU stamp 1.1 s ahead: the next real IMU stamp goes back 1.1 s, which is
    a restart, and it had forgotten the odometry too, so the decimation started over and a set
    followed the last one 20 ms later (a review). The odometry's clock did not step, so only
    the IMU history goes: the sets stay 0.1 s apart, and every odometry message is accounted."""
    adapter, made = _ins_50_hz(NavAdapterConfig(wind_source="parameter", wind_speed=6.0), imu_ahead_ms=1100)
    assert adapter.counters["restarts"] == 1 and adapter.last_restart == "IMU stamps went back 1.1 s"
    assert min(np.diff([m.stamp_ns for m in made])) == 100 * MS and len(made) >= 38


@pytest.mark.parametrize("window", [0.0, 0.1])
@pytest.mark.parametrize("ahead_ms", [150, 500, 900])
def test_one_imu_stamp_less_than_a_second_ahead_costs_no_set(ahead_ms, window):
    """One IMU stamp 0.15-0.9 s ahead (less than 0.1 s is taken as samples lost before a late one), then the real ones: they went back less than a restart,
    so each was refused as out of order until the stream caught up with the glitch, and the
    odometry found no IMU sample (0.5 s ahead: 21 no_imu, 4 of 40 sets lost; a review). The
    glitch is dropped at the next real sample: the same sets as without it."""
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0, angular_acceleration_window=window)
    (adapter, made), (clean, clean_made) = _ins_50_hz(cfg, imu_ahead_ms=ahead_ms), _ins_50_hz(cfg)
    c = adapter.counters
    assert c["imu_glitches"] == 1 and c["imu_out_of_order"] == 0 and c["restarts"] == 0
    assert c["no_imu"] == clean.counters["no_imu"] == (1 if window else 0)  # (the first: no body rate before it)
    assert len(made) == (39 if window else 40)
    for got, want in zip(made, clean_made, strict=True):
        assert_same_set(got, want, tol=0.0)


def test_imu_samples_swapped_or_one_arriving_late_are_not_taken_for_a_glitch():
    """Out of order, but no jump ahead: a sample swapped with its neighbour, or one arriving
    behind three others, is itself refused (the samples after it stay)."""
    def kept(stamps_ms):
        adapter = NavigationAdapter(NavAdapterConfig(wind_source="parameter", wind_speed=6.0))
        for t_ms in stamps_ms:
            adapter.add_imu(ImuSample(T0_NS + t_ms * MS, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)))
        assert adapter.counters["imu_glitches"] == 0
        return adapter.counters["imu_out_of_order"], [(s.stamp_ns - T0_NS) // MS for s in adapter._imu]

    assert kept((0, 10, 20, 40, 30, 50, 60, 70, 80, 45)) == (2, [0, 10, 20, 40, 50, 60, 70, 80])
    # two samples lost, then one from before them; jittered stamps bunched, then a late one (a
    # review: the first rule took 120, and 40 and 41, for glitches)
    assert kept((0, 20, 40, 120, 60, 140)) == (1, [0, 20, 40, 120, 140])
    assert kept((0, 20, 40, 41, 22)) == (1, [0, 20, 40, 41])


@pytest.mark.parametrize("ahead_ms", [150, 500, 900])
def test_one_odometry_stamp_less_than_a_second_ahead_costs_no_set_and_makes_none_wrong(ahead_ms):
    """One odometry stamp 0.15-0.9 s ahead of its instant: it waited for the IMU sample of its
    stamp and was made into a set of the earlier position with the later IMU sample, and the
    real odometry was refused as out of order until the stream caught up (0.5 s: 4 of 40 sets
    lost, the decimation's phase shifted). It is dropped at the next real one (``glitch``):
    the same sets as without it."""
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0)
    (adapter, made), (_, clean_made) = _ins_50_hz(cfg, odometry_ahead_ms=ahead_ms), _ins_50_hz(cfg)
    c = adapter.counters
    assert c["glitch"] == 1 and c["out_of_order"] == 0 and c["restarts"] == 0 and c["no_imu"] == 0
    assert len(made) == 40
    for got, want in zip(made, clean_made, strict=True):
        assert_same_set(got, want, tol=0.0)


def test_an_odometry_swapped_with_its_neighbour_is_refused_not_taken_for_a_glitch():
    """Two odometry messages swapped in transport (no jump ahead): the late one is refused."""
    cfg = NavAdapterConfig(wind_source="parameter", wind_speed=6.0, rate=0.0)
    adapter = NavigationAdapter(cfg)
    made = []
    for t_ms in (0, 100, 200, 400, 300, 500):
        made += adapter.add_imu(ImuSample(T0_NS + t_ms * MS, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)))
    for t_ms in (0, 100, 200, 400, 300, 500):
        made += adapter.add_odometry(ins_view(circle_set(0, stamp=T0_NS + t_ms * MS), cfg, np.eye(3))[0])
    assert _stamps_ms(made) == [0, 100, 200, 400, 500]
    assert adapter.counters["out_of_order"] == 1 and adapter.counters["glitch"] == 0
