"""Attitude: quaternion/matrix round trips and the thesis' aerodynamic frame (§3.1.2) on
hand-built states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_msgs_py.frames import body_axes, matrix_from_quaternion, quaternion_from_matrix, quaternion_is_unit
from kite_sim.sensors import attitude_from_state, rotate_attitude, rotation_matrix

RNG = np.random.default_rng(42)


def random_quaternions(n: int) -> np.ndarray:
    q = RNG.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def test_quaternion_matrix_quaternion_round_trip():
    for q in random_quaternions(2000):
        r = matrix_from_quaternion(q)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(quaternion_from_matrix(r), q, atol=1e-12)


@pytest.mark.parametrize("axis", [np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]),
                                  np.array([1.0, -2.0, 0.5]) / math.sqrt(5.25)])
@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, math.pi / 2, 3.0, math.pi])
def test_matrix_quaternion_matrix_round_trip_all_branches(axis, angle):
    """Rotations near 180° exercise every branch of Shepperd's method."""
    r = rotation_matrix(axis * angle)
    q = quaternion_from_matrix(r)
    assert quaternion_is_unit(q, tolerance=1e-12) and q[3] >= 0.0
    np.testing.assert_allclose(matrix_from_quaternion(q), r, atol=1e-12)
    # the quaternion of a rotation by `angle` about `axis`, up to the w ≥ 0 sign convention
    expected = np.append(math.sin(angle / 2) * axis, math.cos(angle / 2))
    assert abs(abs(np.dot(q, expected)) - 1.0) < 1e-12


def test_kite_overhead_flying_plus_y_in_no_wind():
    """Kite straight above the anchor, flying +y, no wind, pod straight below:
    body x = +y, body z = +z, body y = z × x = −x; a +90° rotation about z."""
    q = attitude_from_state(velocity=[0.0, 20.0, 0.0], wind=[0.0, 0.0, 0.0], pod_vector=[0.0, 0.0, -1.0])
    r = matrix_from_quaternion(q)
    np.testing.assert_allclose(r[:, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(r[:, 1], [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(r[:, 2], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(q, [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)


def test_kite_parked_downwind_in_6_mps_wind():
    """Kite at rest at 30° elevation downwind in a 6 m/s +x wind, pod towards the anchor: the air
    comes from +x, so body x = −x, z = +z and y = −y; a 180° rotation about z."""
    r_kite = 300.0 * np.array([math.cos(math.radians(30)), 0.0, math.sin(math.radians(30))])
    q = attitude_from_state(velocity=np.zeros(3), wind=[6.0, 0.0, 0.0], pod_vector=-r_kite / 300.0)
    np.testing.assert_allclose(matrix_from_quaternion(q), np.diag([-1.0, -1.0, 1.0]), atol=1e-15)
    np.testing.assert_allclose(q, [0, 0, 1, 0], atol=1e-15)


def test_body_frame_is_the_thesis_aerodynamic_frame():
    """e_x ∥ v_a = ṙ − v_w, e_y ∥ p × e_x, e_z = e_x × e_y (§3.1.2); body = (e_x, −e_y, −e_z)."""
    for _ in range(200):
        velocity, wind = RNG.normal(0, 15, 3), RNG.normal(0, 6, 3)
        pod = RNG.standard_normal(3)
        pod /= np.linalg.norm(pod)
        r = matrix_from_quaternion(attitude_from_state(velocity, wind, pod))
        e_x = (velocity - wind) / np.linalg.norm(velocity - wind)
        e_y = np.cross(pod, e_x) / np.linalg.norm(np.cross(pod, e_x))
        e_z = np.cross(e_x, e_y)
        np.testing.assert_allclose(r, np.column_stack((e_x, -e_y, -e_z)), atol=1e-10)
        np.testing.assert_allclose(r, body_axes(velocity - wind, pod), atol=1e-12)
        assert np.dot(r[:, 2], pod) < 0.0  # body z points away from the pod


def test_undefined_frame_is_refused():
    with pytest.raises(ValueError, match="air velocity is zero"):
        attitude_from_state([6.0, 0, 0], [6.0, 0, 0], [0, 0, -1.0])
    with pytest.raises(ValueError, match="parallel"):
        attitude_from_state([0, 0, -10.0], [0, 0, 0], [0, 0, -1.0])


def test_rotated_attitude_stays_unit_and_rotates_by_the_given_angle():
    for q in random_quaternions(500):
        theta = RNG.normal(0.0, 0.05, 3)
        q2 = rotate_attitude(q, theta)
        assert quaternion_is_unit(q2, tolerance=1e-12)
        relative = matrix_from_quaternion(q).T @ matrix_from_quaternion(q2)
        angle = math.acos(min(1.0, (np.trace(relative) - 1) / 2))
        assert angle == pytest.approx(np.linalg.norm(theta), abs=1e-7)
