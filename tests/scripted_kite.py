"""A scripted kite for controller tests (pure, no ROS): consistent measurement sets of a kite
on a circle of latitude, as a sensor suite honouring the contract would publish them."""

from __future__ import annotations

import math

import numpy as np

from kite_msgs_py.frames import body_axes, quaternion_from_matrix
from kite_msgs_py.measurement import MeasurementSet

T0_NS = 1_000_000_000_000  # first stamp: 1000 s


def circle_set(k: int, *, dt: float = 0.1, radius: float = 300.0, speed: float = 20.0,
               elevation: float = math.radians(30.0), wind=(10.0, 0.0, 0.0), phi0: float = -0.3,
               stamp: int | None = None) -> MeasurementSet:
    """Sample k (stamp T0 + k·dt unless ``stamp``) of a kite on the circle of latitude
    ``elevation`` at ``speed``: r, ṙ, r̈ of uniform circular motion about z, apparent wind
    v_w − ṙ and the attitude of the contract's body frame (x along ṙ − v_w, pod towards the
    ground station)."""
    t = k * dt
    om = speed / (radius * math.cos(elevation))
    phi = phi0 + om * t
    ce, se = math.cos(elevation), math.sin(elevation)
    r = radius * np.array([ce * math.cos(phi), ce * math.sin(phi), se])
    v = radius * ce * om * np.array([-math.sin(phi), math.cos(phi), 0.0])
    a = -radius * ce * om * om * np.array([math.cos(phi), math.sin(phi), 0.0])
    vw = np.asarray(wind, dtype=float)
    q = quaternion_from_matrix(body_axes(v - vw, -r / np.linalg.norm(r)))
    return MeasurementSet(T0_NS + round(t * 1e9) if stamp is None else stamp, r, v, a, vw - v, q)
