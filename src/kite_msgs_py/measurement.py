"""The measurement set and the controller's answer: plain data shared by sensors, the
controller, the ROS nodes and the in-process runner (no rclpy).

Time stamps are integer nanoseconds of simulation (or wall) time, so that latency FIFOs,
stamp matching and bag stamps are exact.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["MeasurementSet", "ns_from_seconds", "seconds_from_ns"]


def ns_from_seconds(seconds: float) -> int:
    """Round a time in seconds to integer nanoseconds."""
    return int(round(seconds * 1e9))


def seconds_from_ns(ns: int) -> float:
    return ns * 1e-9


@dataclasses.dataclass(frozen=True)
class MeasurementSet:
    """What the controller sees of the kite at one sample time (ground frame).

    Attributes
    ----------
    stamp_ns : int
        Time the sample was taken [ns] (not the time it was released).
    position : (3,) array
        r [m].
    velocity : (3,) array
        ṙ [m/s].
    acceleration : (3,) array
        Kinematic r̈ [m/s²].
    apparent_wind : (3,) array
        v_w − ṙ [m/s].
    attitude : (4,) array
        Body → ground quaternion (x, y, z, w), see :mod:`kite_msgs_py.frames`.
    """

    stamp_ns: int
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    apparent_wind: np.ndarray
    attitude: np.ndarray

    @property
    def stamp(self) -> float:
        """Sample time [s]."""
        return self.stamp_ns * 1e-9

    def is_finite(self) -> bool:
        return bool(
            np.all(np.isfinite(self.position))
            and np.all(np.isfinite(self.velocity))
            and np.all(np.isfinite(self.acceleration))
            and np.all(np.isfinite(self.apparent_wind))
            and np.all(np.isfinite(self.attitude))
        )
