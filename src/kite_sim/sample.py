"""The plant's readout at one instant: what sensors sample and what the ROS plant node sends."""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["PlantSample"]


@dataclasses.dataclass(frozen=True)
class PlantSample:
    """Kite and tether state at one time, all vectors in the ground frame.

    Attributes
    ----------
    time : float
        Simulation time [s].
    position : (3,) array
        Kite position r relative to the ground attachment [m].
    velocity : (3,) array
        Kite velocity ṙ [m/s].
    acceleration : (3,) array
        Kinematic kite acceleration r̈ [m/s²] (not specific force: gravity is included).
    wind : (3,) array
        Wind velocity v_w at the kite [m/s].
    apparent_wind : (3,) array
        Air velocity relative to the kite, v_w − ṙ [m/s] (what a pitot/vane measures).
    pod_vector : (3,) array
        Unit vector p from the kite towards the control pod [-] (§3.1.2).
    attitude : (4,) array
        Body → ground quaternion (x, y, z, w); body frame as in :mod:`kite_msgs_py.frames`.
    angle_of_attack : float
        α = arccos(p·e_z) + θ_p [rad] (§3.1.2).
    tether_length : float
        Unstretched tether length, the sum of element rest lengths [m].
    ground_force : (3,) array
        Force the tether exerts on the ground attachment [N].
    node_count : int
        Number of moving point masses, the kite included.
    """

    time: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    wind: np.ndarray
    apparent_wind: np.ndarray
    pod_vector: np.ndarray
    attitude: np.ndarray
    angle_of_attack: float
    tether_length: float
    ground_force: np.ndarray
    node_count: int
