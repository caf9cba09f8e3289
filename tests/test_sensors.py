"""Sensors: sample schedule, exact latency FIFO, noise levels, dropout, determinism, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_msgs_py.config import ConfigError
from kite_msgs_py.frames import matrix_from_quaternion, quaternion_is_unit
from kite_sim.sample import PlantSample
from kite_sim.sensors import SensorConfig, SensorSuite, attitude_from_state

MS = 1_000_000  # ns


def plant_sample(time: float, k: int = 0) -> PlantSample:
    """A plausible crosswind state (kite at 45° elevation flying +y)."""
    position = np.array([200.0, 10.0 * math.sin(k), 200.0])
    velocity = np.array([1.0, 25.0, 0.5])
    wind = np.array([6.0, 0.0, 0.0])
    pod = -position / np.linalg.norm(position)
    return PlantSample(
        time=time,
        position=position,
        velocity=velocity,
        acceleration=np.array([0.0, -3.0, 1.0]),
        wind=wind,
        apparent_wind=wind - velocity,
        pod_vector=pod,
        attitude=attitude_from_state(velocity, wind, pod),
        angle_of_attack=0.1,
        tether_length=290.0,
        ground_force=np.array([1000.0, 0.0, 1000.0]),
        node_count=26,
    )


def run(config: SensorConfig, count: int):
    suite = SensorSuite(config)
    truths = []
    for k in range(count):
        stamp = suite.next_sample_ns
        truth = plant_sample(stamp * 1e-9, k)
        truths.append(truth)
        suite.take(truth, stamp_ns=stamp)
    return suite, truths, suite.release(suite.sample_time_ns(count) + suite.latency_ns)


# ----------------------------------------------------------------------------- schedule
def test_sample_grid_is_anchored_at_zero_in_integer_ns():
    suite = SensorSuite()
    assert suite.sample_times_ns(0, 350 * MS) == [0, 100 * MS, 200 * MS, 300 * MS]
    assert suite.sample_times_ns(1, 300 * MS) == [100 * MS, 200 * MS]  # half-open [start, end)
    third = SensorSuite(SensorConfig(rate=3.0))
    assert third.sample_times_ns(0, 2 * 10**9) == [0, 333_333_333, 666_666_667, 10**9, 1_333_333_333,
                                                    1_666_666_667]
    # the grid does not drift: sample 3·10⁶ of a 3 Hz clock is exactly 10⁶ s
    assert third.sample_time_ns(3_000_000) == 10**15


def test_next_sample_advances_past_each_stamp():
    suite = SensorSuite()
    assert suite.next_sample_ns == 0
    suite.take(plant_sample(0.0))
    assert suite.next_sample_ns == 100 * MS
    suite.take(plant_sample(0.1 + 0.2))  # 0.30000000000000004 s rounds to 300 ms
    assert suite.release(300 * MS)[-1].stamp_ns == 300 * MS
    assert suite.next_sample_ns == 400 * MS
    with pytest.raises(ValueError, match="not after"):
        suite.take(plant_sample(0.3))


# ----------------------------------------------------------------------------- latency FIFO
@pytest.mark.parametrize("latency, latency_ns", [(0.0, 0), (0.01, 10 * MS), (0.13, 130 * MS)])
def test_fifo_releases_each_sample_exactly_latency_later(latency, latency_ns):
    suite = SensorSuite(SensorConfig(latency=latency))
    assert suite.latency_ns == latency_ns
    released_at = {}
    stamps = []
    for now in range(0, 3000 * MS + 1, MS):  # 1 ms ticks over 3 s of sim time
        if now == suite.next_sample_ns:
            suite.take(plant_sample(now * 1e-9))
            stamps.append(now)
        for m in suite.release(now):
            released_at[m.stamp_ns] = now
    assert len(stamps) == 31
    assert sorted(released_at) == [s for s in stamps if s + latency_ns <= 3000 * MS]
    assert all(released_at[s] - s == latency_ns for s in released_at)


def _released_ages(config: SensorConfig, samples: int = 2000) -> tuple[list[int], list[int], list]:
    """(stamps, release instants, sets) of ``samples`` grid samples, each released at the
    instant the suite says it is due (as the runner schedules it)."""
    suite = SensorSuite(config)
    stamps, released, sets = [], [], []
    for k in range(samples):
        now = suite.sample_time_ns(k)
        while suite.next_release_ns is not None and suite.next_release_ns < now:
            t = suite.next_release_ns
            for m in suite.release(t):
                released.append(t)
                sets.append(m)
        suite.take(plant_sample(now * 1e-9), stamp_ns=now)
        stamps.append(now)
        for m in suite.release(now):
            released.append(now)
            sets.append(m)
    return stamps, released, sets


def test_latency_jitter_delays_each_set_uniformly_and_in_order():
    """latency 0.1 s + jitter U[0, 0.04 s]: every age is in [0.1, 0.14] s, their mean is the
    uniform's (0.12 s, to 3 standard errors), the sets come out in stamp order with
    non-decreasing release times, and the noise realisation is that of the jitter-free suite."""
    lat, jit = 100 * MS, 40 * MS
    config = SensorConfig(latency=0.1, latency_jitter=0.04, noise_position=0.05, seed=7)
    stamps, released, sets = _released_ages(config)
    ages = np.array(released) - np.array([m.stamp_ns for m in sets])
    assert [m.stamp_ns for m in sets] == stamps[:len(sets)] and len(sets) > 1990
    assert np.all(np.diff(released) >= 0)
    assert ages.min() >= lat and ages.max() <= lat + jit
    # the order-keeping link only lengthens a wait, and never here (jitter < the 0.1-s period)
    assert abs(ages.mean() - (lat + jit / 2)) < 3 * (jit / math.sqrt(12)) / math.sqrt(len(ages))
    _, plain_released, plain = _released_ages(SensorConfig(latency=0.1, noise_position=0.05, seed=7))
    assert all(np.array_equal(a.position, b.position) for a, b in zip(sets, plain))
    assert np.all(np.array(plain_released) - np.array([m.stamp_ns for m in plain]) == lat)


def test_a_jitter_longer_than_the_period_keeps_the_order_and_dropout_leaves_it_alone():
    """jitter 0.3 s at 10 Hz: sets overtake nothing (release times non-decreasing, several at
    one instant, each at least latency after its stamp); with 20 % dropout the kept sets wait
    exactly as without it (the jitter is drawn for lost samples too)."""
    stamps, released, sets = _released_ages(SensorConfig(latency=0.05, latency_jitter=0.3, seed=3), 500)
    assert [m.stamp_ns for m in sets] == stamps[:len(sets)]
    assert np.all(np.diff(released) >= 0) and len(set(released)) < len(released)  # bunched by the link
    assert all(r - m.stamp_ns >= 50 * MS for r, m in zip(released, sets))
    free = _released_ages(SensorConfig(latency=0.05, latency_jitter=0.04, seed=3), 500)
    lossy = _released_ages(SensorConfig(latency=0.05, latency_jitter=0.04, seed=3, dropout_probability=0.2), 500)
    wait = {m.stamp_ns: r - m.stamp_ns for r, m in zip(free[1], free[2])}
    kept = {m.stamp_ns: r - m.stamp_ns for r, m in zip(lossy[1], lossy[2])}
    assert 300 < len(kept) < 450 and all(kept[t] == wait[t] for t in kept)


def test_release_boundary_is_exact_to_the_nanosecond():
    suite = SensorSuite(SensorConfig(latency=0.13))
    suite.take(plant_sample(0.1))
    assert suite.release(230 * MS - 1) == []
    (m,) = suite.release(230 * MS)
    assert m.stamp_ns == 100 * MS and m.stamp == pytest.approx(0.1)  # carries the sample time
    assert (suite.taken, suite.dropped, suite.released, suite.pending) == (1, 0, 1, 0)


def test_ideal_sensors_pass_the_state_through():
    suite, truths, sets = run(SensorConfig(), 5)
    for truth, m in zip(truths, sets):
        np.testing.assert_array_equal(m.position, truth.position)
        np.testing.assert_array_equal(m.velocity, truth.velocity)
        np.testing.assert_array_equal(m.acceleration, truth.acceleration)
        np.testing.assert_array_equal(m.apparent_wind, truth.apparent_wind)
        np.testing.assert_array_equal(m.attitude, truth.attitude)
        assert m.is_finite()


# ----------------------------------------------------------------------------- noise and dropout
NOISY = SensorConfig(
    noise_position=0.5,
    noise_velocity=0.2,
    noise_acceleration=1.5,
    noise_apparent_wind=0.3,
    noise_attitude=0.02,
    seed=5,
)
COUNT = 20_000


@pytest.fixture(scope="module")
def noisy_run():
    return run(NOISY, COUNT)


@pytest.mark.parametrize(
    "channel, sigma",
    [("position", 0.5), ("velocity", 0.2), ("acceleration", 1.5), ("apparent_wind", 0.3)],
)
def test_noise_has_the_configured_standard_deviation(noisy_run, channel, sigma):
    _, truths, sets = noisy_run
    err = np.array([getattr(m, channel) - getattr(t, channel) for t, m in zip(truths, sets)])
    # 20 000 samples per component: the std estimate has 0.5 % standard error
    np.testing.assert_allclose(err.std(axis=0), sigma, rtol=0.03)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=4 * sigma / math.sqrt(COUNT))


def test_attitude_noise_is_a_small_rotation_with_configured_std_per_axis(noisy_run):
    _, truths, sets = noisy_run
    angles = []
    for t, m in zip(truths, sets):
        assert quaternion_is_unit(m.attitude, tolerance=1e-12) and m.attitude[3] >= 0.0
        delta = matrix_from_quaternion(t.attitude).T @ matrix_from_quaternion(m.attitude)
        # log map of a small rotation: θ = angle/(2 sin angle)·vee(R − Rᵀ)
        angle = math.acos(min(1.0, (np.trace(delta) - 1.0) / 2.0))
        vee = np.array([delta[2, 1] - delta[1, 2], delta[0, 2] - delta[2, 0], delta[1, 0] - delta[0, 1]])
        angles.append(vee * (0.5 if angle == 0 else angle / (2.0 * math.sin(angle))))
    np.testing.assert_allclose(np.std(angles, axis=0), 0.02, rtol=0.03)


def test_dropout_rate_and_counters():
    p = 0.2
    suite, _, sets = run(SensorConfig(dropout_probability=p, seed=1), COUNT)
    assert suite.taken == COUNT
    # binomial: std of the rate is sqrt(p(1−p)/N) = 0.0028
    assert abs(suite.dropped / COUNT - p) < 0.012
    assert suite.released == len(sets) == COUNT - suite.dropped
    assert suite.pending == 0


def test_deterministic_and_dropout_does_not_change_the_noise_of_kept_samples():
    _, _, a = run(NOISY, 200)
    _, _, b = run(NOISY, 200)
    assert all(np.array_equal(x.position, y.position) and np.array_equal(x.attitude, y.attitude) for x, y in zip(a, b))
    _, _, c = run(NOISY.replace(dropout_probability=0.5), 200)
    by_stamp = {m.stamp_ns: m for m in a}
    assert 50 < len(c) < 150
    for m in c:
        np.testing.assert_array_equal(m.position, by_stamp[m.stamp_ns].position)
    _, _, d = run(NOISY.replace(seed=6), 200)
    assert not np.array_equal(a[0].position, d[0].position)


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(rate=0.0), "sensors.rate"),
        (dict(rate=-10.0), "sensors.rate"),
        (dict(latency=-0.01), "sensors.latency"),
        (dict(noise_position=-1.0), "sensors.noise_position"),
        (dict(noise_velocity=-1.0), "sensors.noise_velocity"),
        (dict(noise_acceleration=float("inf")), "sensors.noise_acceleration"),
        (dict(noise_apparent_wind=-0.1), "sensors.noise_apparent_wind"),
        (dict(noise_attitude=-0.1), "sensors.noise_attitude"),
        (dict(dropout_probability=1.0), "sensors.dropout_probability"),
        (dict(seed=-3), "sensors.seed"),
    ],
)
def test_invalid_sensor_config_is_refused(changes, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as info:
        SensorConfig(**changes)
    assert "\n" not in str(info.value)


def test_unknown_sensor_key_is_refused():
    with pytest.raises(ConfigError, match="sensors: unknown key 'latency_ms'"):
        SensorConfig.from_dict({"latency_ms": 10})
