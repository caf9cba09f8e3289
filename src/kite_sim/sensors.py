"""On-board sensors: sample the plant into :class:`MeasurementSet` s, with noise, dropout and latency.

The controller of the thesis runs at 10 Hz (§5.3) and degrades when the feedback latency
exceeds 100 ms (§6). :class:`SensorSuite` models what it receives:

* samples on a grid t_k = k/rate anchored at t = 0, in integer nanoseconds;
* per-channel white Gaussian noise (position, velocity, acceleration, apparent wind) and a
  small random rotation of the attitude;
* independent dropout of whole samples (counted, never released);
* a FIFO in simulation time that releases each set ``latency`` after its stamp, plus, with
  ``latency_jitter`` > 0, a uniform random extra delay in [0, latency_jitter] (its own random
  stream; a link keeps the order, so a set is never released before the one taken before it).

Each set carries the time it was taken (``stamp_ns``), not the time it is released.
Frames follow :mod:`kite_msgs_py.frames` (thesis §3.1.2). Plain NumPy; no rclpy.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from fractions import Fraction

import numpy as np

from kite_msgs_py.config import SEED_MAX, Config, param
from kite_msgs_py.frames import body_axes, matrix_from_quaternion, quaternion_from_matrix
from kite_msgs_py.measurement import MeasurementSet, ns_from_seconds
from kite_sim.sample import PlantSample

__all__ = ["SensorConfig", "SensorSuite", "attitude_from_state", "rotate_attitude", "rotation_matrix"]


@dataclasses.dataclass(frozen=True)
class SensorConfig(Config):
    """Sampling rate, latency, noise and dropout of the measurement set (defaults: ideal 10 Hz)."""

    section = "sensors"
    rate: float = param(10.0, gt=0.0, le=1000.0, unit="Hz", doc="sampling rate (thesis §5.3: 10 Hz)")
    latency: float = param(0.0, ge=0.0, le=10.0, unit="s", doc="delay from sampling to release (exact to 1 ns)")
    latency_jitter: float = param(0.0, ge=0.0, le=10.0, unit="s",
                                  doc="each set waits a further uniform random [0, latency_jitter] (in order; own stream)")
    noise_position: float = param(0.0, ge=0.0, unit="m", doc="white-noise std of each component of r")
    noise_velocity: float = param(0.0, ge=0.0, unit="m/s", doc="white-noise std of each component of ṙ")
    noise_acceleration: float = param(0.0, ge=0.0, unit="m/s²", doc="white-noise std of each component of r̈")
    noise_apparent_wind: float = param(0.0, ge=0.0, unit="m/s", doc="white-noise std of each component of v_w − ṙ")
    noise_attitude: float = param(0.0, ge=0.0, le=1.0, unit="rad", doc="std of the attitude error about each body axis")
    dropout_probability: float = param(0.0, ge=0.0, lt=1.0, doc="probability that a sample is lost")
    seed: int = param(0, ge=0, le=SEED_MAX, doc="seed of the PCG64 noise and dropout stream")


def attitude_from_state(velocity: np.ndarray, wind: np.ndarray, pod_vector: np.ndarray) -> np.ndarray:
    """Body → ground quaternion (x, y, z, w) of the thesis' aerodynamic frame (§3.1.2).

    Body x along ṙ − v_w, z = −p made orthogonal to x, y = z × x (see
    :func:`kite_msgs_py.frames.body_axes`; raises ``ValueError`` if the frame is undefined).
    """
    air_velocity = np.asarray(velocity, dtype=float) - np.asarray(wind, dtype=float)
    return quaternion_from_matrix(body_axes(air_velocity, pod_vector))


def rotation_matrix(rotation_vector: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector θ [rad] (axis θ/|θ|, angle |θ|), by Rodrigues' formula."""
    theta = np.asarray(rotation_vector, dtype=float)
    angle = float(np.linalg.norm(theta))
    if angle == 0.0:
        return np.eye(3)
    kx, ky, kz = theta / angle
    k = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def rotate_attitude(quaternion: np.ndarray, rotation_vector: np.ndarray) -> np.ndarray:
    """The attitude rotated by θ [rad] about body axes: R' = R(q)·R(θ); unit, w ≥ 0."""
    return quaternion_from_matrix(matrix_from_quaternion(quaternion) @ rotation_matrix(rotation_vector))


class SensorSuite:
    """Turns :class:`PlantSample` s into delayed, noisy :class:`MeasurementSet` s.

    Use from a runner::

        while running:
            for stamp in sensors.sample_times_ns(t_ns, t_next_ns):   # or sensors.next_sample_ns
                plant.step(stamp * 1e-9 - plant.time)                 # (if stamp is after plant.time)
                sensors.take(plant.sample(), stamp)
            for m in sensors.release(now_ns):
                controller.update(m)

    (``kite_sim.runner.ClosedLoop`` is this loop, with the event times in integer ns.)

    Random numbers: per sample one uniform (dropout) then 15 normals (3 each for position,
    velocity, acceleration, apparent wind and the attitude rotation vector) are always drawn, so enabling noise on one channel or dropout
    does not change the noise realisation of the others.
    """

    def __init__(self, config: SensorConfig | None = None) -> None:
        self.config = config or SensorConfig()
        c = self.config
        # Fraction arithmetic keeps the sample grid exact for any rate (k·10⁹/rate rounded once)
        self._period_ns = Fraction(10**9) / Fraction(c.rate)
        self.latency_ns = ns_from_seconds(c.latency)
        self._sigmas = np.repeat(
            [c.noise_position, c.noise_velocity, c.noise_acceleration, c.noise_apparent_wind, c.noise_attitude], 3
        )
        self._rng = np.random.Generator(np.random.PCG64(c.seed))
        self.jitter_ns = ns_from_seconds(c.latency_jitter)
        # a stream of its own: jitter on or off leaves the noise and dropout realisation alone
        self._jitter_rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([c.seed, 1])))
        #: (release time [ns], set), in stamp order and with non-decreasing release times
        self._fifo: collections.deque[tuple[int, MeasurementSet]] = collections.deque()
        self._next_index = 0
        self._last_stamp: int | None = None
        self.taken = 0  #: samples taken (dropped ones included)
        self.dropped = 0  #: samples lost to dropout
        self.released = 0  #: sets handed out by release()

    # ---------------------------------------------------------------- schedule
    @property
    def period_ns(self) -> float:
        """Nominal sample period [ns] (exact grid times come from :meth:`sample_time_ns`)."""
        return float(self._period_ns)

    def sample_time_ns(self, index: int) -> int:
        """Time of sample ``index`` [ns]: round(index·10⁹/rate)."""
        return round(index * self._period_ns)

    def sample_times_ns(self, start_ns: int, end_ns: int) -> list[int]:
        """Grid sample times t with start_ns ≤ t < end_ns [ns], in order."""
        k = max(math.ceil(Fraction(start_ns) / self._period_ns) - 1, 0)
        while self.sample_time_ns(k) < start_ns:
            k += 1
        times = []
        while (t := self.sample_time_ns(k)) < end_ns:
            times.append(t)
            k += 1
        return times

    @property
    def next_sample_ns(self) -> int:
        """The first grid sample time after the last sample taken [ns] (0 before any)."""
        return self.sample_time_ns(self._next_index)

    # ---------------------------------------------------------------- sampling
    def take(self, sample: PlantSample, stamp_ns: int | None = None) -> None:
        """Measure ``sample`` (stamp: ``stamp_ns`` or its time rounded to ns) into the FIFO."""
        stamp = ns_from_seconds(sample.time) if stamp_ns is None else int(stamp_ns)
        if self._last_stamp is not None and stamp <= self._last_stamp:
            raise ValueError(f"sample stamp {stamp} ns is not after the previous one ({self._last_stamp} ns)")
        self._last_stamp = stamp
        while self.sample_time_ns(self._next_index) <= stamp:
            self._next_index += 1
        self.taken += 1
        lost = self._rng.random() < self.config.dropout_probability
        noise = self._rng.standard_normal(15) * self._sigmas
        # drawn for a lost sample too, so dropout leaves the jitter of the others alone
        jitter = int(self._jitter_rng.integers(0, self.jitter_ns, endpoint=True)) if self.jitter_ns else 0
        if lost:
            self.dropped += 1
            return
        attitude = np.array(sample.attitude, dtype=float)
        if self.config.noise_attitude > 0.0:
            attitude = rotate_attitude(attitude, noise[12:15])
        release = stamp + self.latency_ns + jitter
        if self._fifo and release < self._fifo[-1][0]:
            release = self._fifo[-1][0]  # the link keeps the order
        self._fifo.append((release, MeasurementSet(
            stamp_ns=stamp,
            position=np.asarray(sample.position, dtype=float) + noise[0:3],
            velocity=np.asarray(sample.velocity, dtype=float) + noise[3:6],
            acceleration=np.asarray(sample.acceleration, dtype=float) + noise[6:9],
            apparent_wind=np.asarray(sample.apparent_wind, dtype=float) + noise[9:12],
            attitude=attitude,
        )))

    def release(self, now_ns: int) -> list[MeasurementSet]:
        """Pop, in stamp order, every set whose release time (stamp + latency, + its jitter)
        is ≤ now_ns (exact integer ns)."""
        out = []
        while self._fifo and self._fifo[0][0] <= now_ns:
            out.append(self._fifo.popleft()[1])
        self.released += len(out)
        return out

    @property
    def next_release_ns(self) -> int | None:
        """When the oldest pending set is due [ns], or None when the FIFO is empty."""
        return self._fifo[0][0] if self._fifo else None

    @property
    def pending(self) -> int:
        """Sets taken but not yet released."""
        return len(self._fifo)
