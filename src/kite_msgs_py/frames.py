"""Frame and attitude conventions of the interface contract (see ``docs/interface.md``).

Ground frame ``ground``: origin at the tether's ground attachment, x downwind (along the
mean wind), z up, y = z × x.

Body frame: x forward, along the kite's velocity relative to the air ṙ − v_w (the thesis'
e_x of §3.1.2); z away from the control pod, i.e. −p made orthogonal to x (the thesis' −e_z);
y = z × x (the thesis' −e_y, so a positive side-force coefficient pushes along +y, to the
kite's left).

Quaternions are (x, y, z, w) as in ``geometry_msgs/Quaternion`` and rotate body vectors into
the ground frame: v_ground = R(q) v_body with R's columns the body axes in ground coordinates.

Plain NumPy; importing this module does not import rclpy.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "body_axes",
    "quaternion_from_matrix",
    "matrix_from_quaternion",
    "quaternion_is_unit",
]


def body_axes(air_velocity: np.ndarray, pod_vector: np.ndarray) -> np.ndarray:
    """Body axes as the columns of a rotation matrix (body → ground).

    Parameters
    ----------
    air_velocity : (3,) array
        Kite velocity relative to the air, ṙ − v_w [m/s] (the thesis' v_a of §3.1.2).
    pod_vector : (3,) array
        Unit vector from the kite towards the control pod, p [-].

    Returns
    -------
    (3, 3) array whose columns are body x, y, z in ground coordinates.

    Raises
    ------
    ValueError
        If the air velocity is zero or parallel to the pod vector (frame undefined).
    """
    v = np.asarray(air_velocity, dtype=float)
    p = np.asarray(pod_vector, dtype=float)
    speed = np.linalg.norm(v)
    if not speed > 0.0:
        raise ValueError("body frame undefined: air velocity is zero")
    x = v / speed
    z = -(p - np.dot(p, x) * x)
    nz = np.linalg.norm(z)
    if not nz > 1e-12:
        raise ValueError("body frame undefined: pod vector is parallel to the air velocity")
    z /= nz
    y = np.cross(z, x)
    return np.column_stack((x, y, z))


def quaternion_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a proper rotation matrix, with w ≥ 0.

    Shepperd's method: picks the largest of the four squared components for accuracy.
    """
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > max(m[0, 0], m[1, 1], m[2, 2]):
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] >= m[1, 1] and m[0, 0] >= m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] >= m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0.0 else q


def matrix_from_quaternion(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrix (body → ground) of a unit quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(quaternion, dtype=float)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_is_unit(quaternion: np.ndarray, tolerance: float = 1e-3) -> bool:
    """True when all four components are finite and | |q| − 1 | ≤ tolerance."""
    q = np.asarray(quaternion, dtype=float)
    return bool(q.shape == (4,) and np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) <= tolerance)
